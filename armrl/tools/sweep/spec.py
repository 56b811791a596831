"""The sweep file: its keys, validated, and the grid and random points it resolves to.

See :mod:`armrl.tools.sweep` for the format.
"""

from __future__ import annotations

import copy
import itertools
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from armrl.config import read_toml
from armrl.errors import ConfigError
from armrl.model.data import resolve
from armrl.train.presets import EXPERIMENTS, TrainConfig, config_from_table

TOP_KEYS = (
    "name",
    "experiment",
    "table1",
    "metric",
    "mode",
    "seeds",
    "samples",
    "random_seed",
    "config",
    "grid",
    "random",
)
METRICS = {
    "final_successes": "max",
    "final_steps": "min",
    "mean_successes": "max",
}
METRIC_HELP = (
    "final_successes (successes in the last cycle), final_steps (mean steps per trial in "
    "the last cycle), mean_successes (mean over cycles) or cycle_to_P (first cycle with at "
    "least P % successes, e.g. cycle_to_90)"
)


@dataclass(frozen=True)
class Point:
    """One grid point: its id, the swept values and the resolved configuration."""

    id: str
    params: dict[str, Any]
    config: TrainConfig


@dataclass(frozen=True)
class Sweep:
    """A validated sweep file."""

    path: Path
    name: str
    metric: str
    mode: str
    keys: tuple[str, ...]
    log_keys: frozenset[str]
    seeds: tuple[int, ...]
    points: tuple[Point, ...]


def _flatten(table: dict, prefix: str = "", leaf: Callable[[dict], bool] | None = None) -> dict:
    """``{"agent": {"beta": v}}`` -> ``{"agent.beta": v}`` (tables that are ``leaf`` kept)."""
    out = {}
    for key, value in table.items():
        full = f"{prefix}{key}"
        if isinstance(value, dict) and not (leaf and leaf(value)):
            out.update(_flatten(value, full + ".", leaf))
        else:
            out[full] = value
    return out


def _assign(table: dict, key: str, value: Any) -> None:
    node = table
    parts = key.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(f"{key}: {part} is not a table")
    node[parts[-1]] = value


def _metric_mode(metric: Any, mode: Any) -> tuple[str, str]:
    if not isinstance(metric, str):
        raise ConfigError(f"metric: expected a string, got {metric!r}")
    match = re.fullmatch(r"cycle_to_(\d+)", metric)
    if match:
        if not 1 <= int(match.group(1)) <= 100:
            raise ConfigError(f"metric: {metric!r}: the percentage must be 1 to 100")
        default = "min"
    elif metric in METRICS:
        default = METRICS[metric]
    else:
        raise ConfigError(f"metric: unknown metric {metric!r}; use {METRIC_HELP}")
    if mode is None:
        mode = default
    if mode not in ("max", "min"):
        raise ConfigError(f"mode: must be 'max' or 'min', got {mode!r}")
    return metric, mode


def _seeds(value: Any, start: int) -> tuple[int, ...]:
    if isinstance(value, int) and not isinstance(value, bool):
        if not 1 <= value <= 4096:
            raise ConfigError(f"seeds: a count must be 1 to 4096, got {value}")
        return tuple(range(start, start + value))
    if not isinstance(value, list) or not value:
        raise ConfigError(f"seeds: expected a count or a non-empty list of seeds, got {value!r}")
    for s in value:
        if isinstance(s, bool) or not isinstance(s, int) or s < 0:
            raise ConfigError(f"seeds: expected non-negative integers, got {s!r}")
    if value != list(range(value[0], value[0] + len(value))):
        raise ConfigError(
            f"seeds: must be consecutive integers ({value!r} is not): the seeds of a point "
            "are the lanes seed, seed+1, ... of one trainer"
        )
    return tuple(value)


def _random_specs(table: Any) -> dict[str, dict]:
    if not isinstance(table, dict):
        raise ConfigError(f"random: expected a table, got {table!r}")
    specs = _flatten(table, leaf=lambda t: "low" in t or "high" in t)
    out = {}
    for key, spec in specs.items():
        where = f"random.{key}"
        if not isinstance(spec, dict):
            raise ConfigError(f"{where}: expected a table {{low, high, log}}, got {spec!r}")
        unknown = sorted(set(spec) - {"low", "high", "log"})
        if unknown:
            raise ConfigError(f"{where}.{unknown[0]}: unknown key (known keys: high, log, low)")
        for bound in ("low", "high"):
            v = spec.get(bound)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"{where}.{bound}: expected a finite number, got {v!r}")
        log = spec.get("log", False)
        if not isinstance(log, bool):
            raise ConfigError(f"{where}.log: expected true or false, got {log!r}")
        if not spec["low"] < spec["high"]:
            raise ConfigError(f"{where}: low must be < high, got {spec['low']} and {spec['high']}")
        if log and spec["low"] <= 0:
            raise ConfigError(f"{where}.low: must be > 0 with log = true, got {spec['low']}")
        if key in ("experiment", "seed", "seeds", "scene", "urdf", "steps"):
            raise ConfigError(f"{where}: {key} cannot be sampled at random")
        out[key] = {"low": float(spec["low"]), "high": float(spec["high"]), "log": log}
    return out


KINDS = {"scene": "scenes", "urdf": "urdf"}  # the packaged folder of each path key


def _resolve_path(value: Any, base: Path, kind: str) -> Any:
    """A relative scene or URDF path, from the sweep file's folder (or a packaged name)."""
    if isinstance(value, str) and value and not Path(value).is_absolute():
        return str(resolve(kind, value, base).resolve())
    return value


def _base_table(value: Any, base_dir: Path) -> tuple[dict, Path | None, str | None]:
    """The sweep's ``config`` key: an inline table of overrides or a config file's path.

    Parameters
    ----------
    value
        The ``config`` key's value.
    base_dir
        The sweep file's directory, against which a relative path is resolved.

    Returns
    -------
    tuple
        The table (relative ``scene`` and ``urdf`` resolved against the directory of the
        file they are written in), the config file (``None`` for an inline table) and the
        file's ``experiment`` (``None`` for an inline table or a file without one).

    Raises
    ------
    ConfigError
        Naming the key: not a table or a path, a file that cannot be read, ``seed``,
        ``seeds`` or ``experiment`` in an inline table, a file's unknown experiment.
    """
    if isinstance(value, dict):
        base, file, file_experiment = copy.deepcopy(value), None, None
        for key in ("seed", "seeds", "experiment"):
            if key in base:
                name = "the top-level `seeds` key" if key != "experiment" else "`experiment`"
                raise ConfigError(f"config.{key}: set it with {name}, not in [config]")
    elif isinstance(value, str) and value:
        file = (base_dir / value).resolve()
        try:
            base = read_toml(file)
        except ConfigError as exc:
            raise ConfigError(f"config: {exc}") from None
        base_dir = file.parent
        file_experiment = base.pop("experiment", None)
        if file_experiment is not None and file_experiment not in EXPERIMENTS:
            raise ConfigError(
                f"config: {file}: experiment: must be one of {list(EXPERIMENTS)}, "
                f"got {file_experiment!r}"
            )
    else:
        raise ConfigError(
            "config: expected a table of overrides or the path of a config TOML file, "
            f"got {value!r}"
        )
    for key in ("scene", "urdf"):
        if key in base:
            base[key] = _resolve_path(base[key], base_dir, KINDS[key])
    return base, file, file_experiment


def parse_sweep(table: dict, path: Path | str = "sweep.toml") -> Sweep:
    """Validate a sweep table and resolve its points.

    ``config`` is an inline table of overrides of the experiment's preset or the path
    of a config TOML file (a run's ``config.toml``, or a file for ``armrl train
    --config``), relative to the sweep file.  A file's ``experiment`` is the base
    experiment (``experiment`` may repeat it, and the grid cannot sweep it) and its
    lanes are the default ``seeds``; a top-level ``seeds`` count starts at its ``seed``.
    Relative ``scene`` and ``urdf`` paths are taken relative to the file they are
    written in.

    Raises
    ------
    ConfigError
        Naming the key: unknown keys, bad values, grid or random values that do not
        make a valid :class:`~armrl.train.presets.TrainConfig`.
    """
    path = Path(path)
    base_dir = path.resolve().parent
    unknown = sorted(set(table) - set(TOP_KEYS))
    if unknown:
        raise ConfigError(f"{unknown[0]}: unknown key (known keys: {', '.join(TOP_KEYS)})")
    name = table.get("name", path.stem)
    if not isinstance(name, str):
        raise ConfigError(f"name: expected a string, got {name!r}")
    table1 = table.get("table1", False)
    if not isinstance(table1, bool):
        raise ConfigError(f"table1: expected true or false, got {table1!r}")
    metric, mode = _metric_mode(table.get("metric", "final_successes"), table.get("mode"))

    base, file, file_experiment = _base_table(table.get("config", {}), base_dir)
    experiment = table.get("experiment", file_experiment or "ahc-pos")
    if experiment not in EXPERIMENTS:
        raise ConfigError(f"experiment: must be one of {list(EXPERIMENTS)}, got {experiment!r}")
    if file_experiment and experiment != file_experiment:
        raise ConfigError(
            f"experiment: {experiment!r} differs from the experiment {file_experiment!r} of "
            f"the config file {file}; name it in one of them"
        )
    try:
        base_config = config_from_table(base, experiment, table1=table1)
    except ConfigError as exc:
        raise ConfigError(f"config: {file}: {exc}" if file else f"config.{exc}") from None
    seeds = _seeds(table.get("seeds", base_config.seeds), base_config.seed)
    if base_config.steps:
        where = f"config: {file}: steps" if file else "config.steps"
        raise ConfigError(f"{where}: a sweep's budget is its cycles; leave steps at 0")

    grid = table.get("grid", {})
    if not isinstance(grid, dict):
        raise ConfigError(f"grid: expected a table, got {grid!r}")
    grid = _flatten(grid)
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"grid.{key}: expected a non-empty list of values, got {values!r}")
        if key in ("seed", "seeds"):
            raise ConfigError(f"grid.{key}: set the seeds with the top-level `seeds` key")
        if key == "steps":
            raise ConfigError("grid.steps: a sweep's budget is its cycles; sweep cycles")
    if file_experiment and "experiment" in grid:
        raise ConfigError(
            f"grid.experiment: the config file {file} sets experiment = {file_experiment!r} "
            "(a run's config.toml holds that experiment's control and agent keys); sweep "
            "experiments with an inline [config] or a config file without `experiment`"
        )
    random_specs = _random_specs(table.get("random", {}))
    for key in random_specs:
        if key in grid:
            raise ConfigError(f"random.{key}: also swept in [grid]; sweep it in one of them")
    samples = table.get("samples", 1)
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise ConfigError(f"samples: expected a positive integer, got {samples!r}")
    if samples > 1 and not random_specs:
        raise ConfigError("samples: more than 1 sample needs a [random] table to sample from")
    random_seed = table.get("random_seed", 0)
    if isinstance(random_seed, bool) or not isinstance(random_seed, int) or random_seed < 0:
        raise ConfigError(f"random_seed: expected a non-negative integer, got {random_seed!r}")

    rng = np.random.default_rng(random_seed)
    keys = tuple(grid) + tuple(random_specs)
    points = []
    for _ in range(samples):
        for combo in itertools.product(*grid.values()):
            params = dict(zip(grid, combo, strict=True))
            for key, spec in random_specs.items():
                u = float(rng.random())
                if spec["log"]:
                    lo, hi = math.log(spec["low"]), math.log(spec["high"])
                    params[key] = float(math.exp(lo + u * (hi - lo)))
                else:
                    params[key] = spec["low"] + u * (spec["high"] - spec["low"])
            pid = f"p{len(points):03d}"
            config = _point_config(base, experiment, table1, params, seeds, base_dir, pid, grid)
            points.append(Point(pid, params, config))
    return Sweep(
        path=path,
        name=name,
        metric=metric,
        mode=mode,
        keys=keys,
        log_keys=frozenset(k for k, s in random_specs.items() if s["log"]),
        seeds=seeds,
        points=tuple(points),
    )


def _point_config(base, experiment, table1, params, seeds, base_dir, pid, grid) -> TrainConfig:
    table = copy.deepcopy(base)
    for key, value in params.items():
        section = "grid" if key in grid else "random"
        if key == "experiment":
            experiment = value
            continue
        if key in ("scene", "urdf"):
            value = _resolve_path(value, base_dir, KINDS[key])
        try:
            _assign(table, key, value)
        except ConfigError as exc:
            raise ConfigError(f"{section}.{exc}") from None
    table["seed"], table["seeds"] = seeds[0], len(seeds)
    try:
        if not isinstance(experiment, str) or experiment not in EXPERIMENTS:
            raise ConfigError(f"experiment: must be one of {list(EXPERIMENTS)}, got {experiment!r}")
        return config_from_table(table, experiment, table1=table1)
    except ConfigError as exc:
        key, _, rest = str(exc).partition(": ")
        for swept in params:
            if key == swept or swept.startswith(key + ".") or key.startswith(swept + "."):
                section = "grid" if swept in grid else "random"
                raise ConfigError(f"{section}.{swept} = {params[swept]!r}: {key}: {rest}") from None
        raise ConfigError(f"point {pid} {params}: {exc}") from None


def load_sweep(path: Path | str) -> Sweep:
    """Read and validate a sweep file; errors name the file and the key."""
    path = Path(path)
    table = read_toml(path)
    try:
        return parse_sweep(table, path)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
