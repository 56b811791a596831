"""Typed, validated configuration tables.

Every configuration in armrl is a frozen dataclass whose fields carry their
checks in ``metadata``.  :func:`from_table` builds one from a TOML table and
raises an error naming the offending key (``sim.dt``) for unknown keys, wrong
types and values out of range, so that a typo never passes silently.

A field typed as a union of config dataclasses (the learner: AHC or Q) takes the one
whose ``kind`` the table names, so a key that does not apply to that one is an unknown
key like any other.

Checks that relate several fields of one dataclass live in its ``__post_init__``,
which raises :class:`~armrl.errors.ConfigError` with a message that starts with the
field's own name (``sigma_min: ...``); :func:`from_table` puts the table's key in
front (``agent.sigma_min: ...``).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

from armrl.errors import ConfigError

T = TypeVar("T")
# a seed is a non-negative 32-bit integer, as numpy's legacy seeding takes it; seed + lane
# then fits every integer array
SEED_MAX = 2**32 - 1


def field(
    default: Any,
    *,
    gt: float | None = None,
    ge: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    choices: tuple[Any, ...] | None = None,
    doc: str = "",
) -> Any:
    """A dataclass field with range or choice checks applied by :func:`from_table`."""
    meta = {"gt": gt, "ge": ge, "le": le, "lt": lt, "choices": choices, "doc": doc}
    if isinstance(default, (list, dict)):
        return dataclasses.field(default_factory=lambda: type(default)(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def read_toml(path: Path, error: type[ValueError] = ConfigError) -> dict[str, Any]:
    """Read a TOML file, turning I/O and syntax problems into ``error`` naming the file."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise error(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{path}: cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: invalid TOML: {exc}") from None


def _check_number(value: Any, key: str, kind: type, error: type[ValueError]) -> Any:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise error(f"{key}: expected a number, got {value!r}")
    if kind is int:
        if isinstance(value, float) and not value.is_integer():
            raise error(f"{key}: expected an integer, got {value!r}")
        return int(value)
    if not math.isfinite(value):
        raise error(f"{key}: must be finite, got {value!r}")
    return float(value)


def _coerce(value: Any, hint: Any, key: str, error: type[ValueError]) -> Any:
    origin = typing.get_origin(hint)
    if origin in (types.UnionType, typing.Union):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None:
            return None
        if len(args) > 1 and all(dataclasses.is_dataclass(a) for a in args):
            return from_table(_tagged(value, args, key, error), value, key, error)
        return _coerce(value, args[0], key, error)
    if hint is float or hint is int:
        return _check_number(value, key, hint, error)
    if hint is bool:
        if not isinstance(value, bool):
            raise error(f"{key}: expected true or false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise error(f"{key}: expected a string, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, (list, tuple)):
            raise error(f"{key}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{key}[{i}]", error) for i, v in enumerate(value))
        if len(value) != len(args):
            raise error(f"{key}: expected {len(args)} values, got {len(value)}")
        return tuple(
            _coerce(v, a, f"{key}[{i}]", error)
            for i, (v, a) in enumerate(zip(value, args, strict=True))
        )
    if dataclasses.is_dataclass(hint):
        return from_table(hint, value, key, error)
    raise TypeError(f"unsupported config type {hint!r} for {key}")  # programming error


def _tagged(value: Any, options: list[type], key: str, error: type[ValueError]) -> type:
    """The dataclass among ``options`` whose ``kind`` default is the table's ``kind``: a
    union of configs is told apart by that key (``[agent] kind = "q"``)."""
    kinds = {f.default: cls for cls in options for f in dataclasses.fields(cls) if f.name == "kind"}
    if not isinstance(value, dict):
        raise error(f"{key}: expected a table, got {value!r}")
    if "kind" not in value:
        raise error(f"{key}.kind: required key is missing (one of {list(kinds)})")
    if value["kind"] not in kinds:
        raise error(f"{key}.kind: must be one of {list(kinds)}, got {value['kind']!r}")
    return kinds[value["kind"]]


def _check_range(value: Any, f: dataclasses.Field, key: str, error: type[ValueError]) -> None:
    m = f.metadata
    if m.get("choices") is not None and value not in m["choices"]:
        raise error(f"{key}: must be one of {list(m['choices'])}, got {value!r}")
    values = value if isinstance(value, tuple) else (value,)
    for v in values:
        if not isinstance(v, (int, float)) or v is None:
            continue
        for name, ok, sign in (
            ("gt", lambda a, b: a > b, ">"),
            ("ge", lambda a, b: a >= b, ">="),
            ("lt", lambda a, b: a < b, "<"),
            ("le", lambda a, b: a <= b, "<="),
        ):
            bound = m.get(name)
            if bound is not None and not ok(v, bound):
                raise error(f"{key}: must be {sign} {bound}, got {v!r}")


def from_table(
    cls: type[T], table: Any, prefix: str = "", error: type[ValueError] = ConfigError
) -> T:
    """Build dataclass ``cls`` from a TOML table, validating every key.

    Parameters
    ----------
    cls
        A dataclass whose fields were declared with :func:`field` (or plain defaults).
    table
        The mapping read from TOML.
    prefix
        The dotted key of ``table`` itself, used in error messages.
    error
        The exception class to raise.

    Raises
    ------
    error
        Naming the full key, for unknown keys, missing required keys, wrong types,
        out-of-range values and the checks of the dataclass's ``__post_init__``.
    """
    where = prefix or "top level"
    if not isinstance(table, dict):
        raise error(f"{where}: expected a table, got {table!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise error(
            f"{prefix + '.' if prefix else ''}{unknown[0]}: unknown key "
            f"(known keys: {', '.join(sorted(fields))})"
        )
    kwargs = {}
    for name, f in fields.items():
        key = f"{prefix}.{name}" if prefix else name
        if name not in table:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise error(f"{key}: required key is missing")
            continue
        value = _coerce(table[name], hints[name], key, error)
        _check_range(value, f, key, error)
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except ConfigError as exc:  # a check between fields, in __post_init__
        raise error(f"{prefix}.{exc}" if prefix else str(exc)) from None


def to_table(obj: Any) -> dict[str, Any]:
    """The TOML-ready table of a config dataclass (tuples become lists, None is dropped)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if value is None:
            continue
        if dataclasses.is_dataclass(value):
            value = to_table(value)
        elif isinstance(value, tuple):
            value = [to_table(v) if dataclasses.is_dataclass(v) else v for v in value]
        out[f.name] = value
    return out
