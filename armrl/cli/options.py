"""What the command line accepts: number types with their bounds, output paths checked
before any work, and a help formatter that states every option's default.

Every option of every subcommand is one of these types (or a choice), so a value out of
bounds is one ``usage`` line and exit status 2 from argparse, never a traceback from the
work it would have started.  ``tests/test_cli_fuzz.py`` holds the commands to that.
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from armrl.config import SEED_MAX
from armrl.errors import ConfigError


def integer(low: int | None = None, high: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer in ``[low, high]`` (either bound may be open)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if low is not None and value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {text}")
        if high is not None and value > high:
            raise argparse.ArgumentTypeError(f"must be <= {high}, got {text}")
        return value

    parse.__name__ = "integer"  # argparse names the type in its messages
    return parse


def number(
    low: float | None = None, *, above: bool = False, high: float | None = None
) -> Callable[[str], float]:
    """An argparse type: a finite float, at least ``low`` (greater than it if ``above``) and
    at most ``high``."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be finite, got {text}")
        if low is not None and (value <= low if above else value < low):
            raise argparse.ArgumentTypeError(f"must be {'>' if above else '>='} {low}, got {text}")
        if high is not None and value > high:
            raise argparse.ArgumentTypeError(f"must be <= {high:g}, got {text}")
        return value

    parse.__name__ = "number"
    return parse


def integer_list(choices: tuple[int, ...]) -> Callable[[str], tuple[int, ...]]:
    """An argparse type: comma-separated integers, each one of ``choices`` and each once
    (``--links 2,3,4,5``)."""

    def parse(text: str) -> tuple[int, ...]:
        try:
            values = tuple(int(part) for part in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected comma-separated integers, got {text!r}"
            ) from None
        allowed = ", ".join(map(str, choices))
        if any(value not in choices for value in values):
            raise argparse.ArgumentTypeError(f"each must be one of {allowed}, got {text}")
        if len(set(values)) != len(values):
            raise argparse.ArgumentTypeError(f"each of {allowed} at most once, got {text}")
        return values

    parse.__name__ = "integer list"
    return parse


POSITIVE = integer(1)
SEED = integer(0, SEED_MAX)
PORT = integer(1, 65535)


def directory(text: str) -> str:
    """An argparse type: an existing directory, returned as given (``--package-dir``)."""
    if not os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"not a directory: {text!r}")
    return text


class DefaultsFormatter(argparse.HelpFormatter):
    """Help that states each option's default: ``(default X)`` is appended to a help text
    that does not mention its default itself; a flag's is ``off``.  An option whose default
    is ``None`` must say in its own words what happens without it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "default" in text or action.required or not action.option_strings:
            return text
        if action.default is None or action.default is argparse.SUPPRESS:
            return text
        shown = "off" if action.default is False else "%(default)s"
        return f"{text} (default {shown})" if text else f"default {shown}"


def check_output(path: str | os.PathLike, option: str, folder: bool = False) -> Path:
    """``path`` as an output of ``option``, checked before any work is done: a file's
    folder must exist; a folder (``folder``) may be made, below an existing folder; either
    way nothing in the way may be a file, and the folder must be writable.

    Raises
    ------
    ConfigError
        Naming the option, the path and what is wrong with it.
    """
    out = Path(path)
    if folder and out.exists() and not out.is_dir():
        raise ConfigError(f"{option} {out}: exists and is not a directory")
    if not folder and out.is_dir():
        raise ConfigError(f"{option} {out}: is a directory; name a file")
    above = next(p for p in (out.parent, *out.parent.parents) if p.exists() or p == p.parent)
    if not above.is_dir():
        raise ConfigError(f"{option} {out}: {above} is a file, not a directory")
    if not folder and above != out.parent:
        raise ConfigError(f"{option} {out}: the directory {out.parent} does not exist")
    # where the output will be written: an existing folder itself, else the folder above
    target = out if folder and out.is_dir() else above
    try:  # a real write: permission bits say nothing of read-only mounts, or to root
        with tempfile.TemporaryFile(dir=target):
            pass
    except OSError as exc:
        raise ConfigError(f"{option} {out}: cannot write in {target}: {exc.strerror}") from None
    if not folder and out.exists() and not os.access(out, os.W_OK):
        raise ConfigError(f"{option} {out}: exists and cannot be overwritten")
    return out
