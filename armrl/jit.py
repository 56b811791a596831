"""Compiled kernels whose cache stays fresh: :func:`kernel` is ``numba.njit(cache=True)``.

numba keys a cached function on its own source file only (its modification time and
size).  armrl's kernels inline each other across modules (the fused training loop of
:mod:`armrl.train.fused` inlines the learners, the tile coder and the simulator's step)
and read constants of other modules (event codes, array layouts), so after an edit there
numba would silently run the old code.  :func:`kernel` therefore adds to each kernel's
cache key a digest of every armrl module that defines kernels and of every armrl module
those import: any edit to one of them recompiles the kernels on their next call, and an
unchanged tree loads them from the cache.  ``tests/test_jit.py`` shows this on a copy of
the package.
"""

from __future__ import annotations

import hashlib
import re
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numba as nb

ROOT = Path(__file__).resolve().parent
_IMPORT = re.compile(rb"^\s*from armrl((?:\.\w+)*) import ([\w, ()]+)", re.MULTILINE)


def _module_file(name: str) -> Path | None:
    """The source file of module ``armrl.<name>`` (``name`` dotted, possibly empty)."""
    base = ROOT.joinpath(*name.split(".")) if name else ROOT
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def _imports(path: Path) -> set[Path]:
    """The armrl modules that ``path`` imports (``from armrl.x import y`` forms)."""
    out = set()
    for module, names in _IMPORT.findall(path.read_bytes()):
        base = module.decode().lstrip(".")
        for name in re.findall(r"\w+", names.decode()):
            sub = _module_file(f"{base}.{name}" if base else name)  # a submodule imported
            if sub is not None:
                out.add(sub)
        found = _module_file(base)
        if found is not None:
            out.add(found)
    return out


def sources_digest() -> str:
    """SHA-256 of the kernel modules of armrl and of the armrl modules they import."""
    todo = [p for p in sorted(ROOT.rglob("*.py")) if b"from armrl.jit import" in p.read_bytes()]
    seen: set[Path] = set()
    while todo:
        path = todo.pop()
        if path not in seen:
            seen.add(path)
            todo.extend(_imports(path) - seen)
    digest = hashlib.sha256()
    for path in sorted(seen | {Path(__file__).resolve()}):
        digest.update(path.relative_to(ROOT).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


SOURCES = sources_digest()


def kernel(fn: Callable | None = None, **options: Any):
    """``numba.njit(cache=True, **options)`` whose cache is keyed on :data:`SOURCES` too.

    Use as ``@kernel`` or ``@kernel(inline="always")``.
    """

    def compile_(f: Callable):
        dispatcher = nb.njit(cache=True, **options)(f)
        try:  # numba internals: the stamp its cache index is checked against
            cache_file = dispatcher._cache._cache_file
            cache_file._source_stamp = (cache_file._source_stamp, SOURCES)
        except AttributeError:
            warnings.warn(
                f"{f.__qualname__}: numba's cache layout is not the expected one, so this "
                "kernel is compiled on every run",
                RuntimeWarning,
                stacklevel=3,
            )
            dispatcher = nb.njit(**options)(f)
        return dispatcher

    return compile_(fn) if fn is not None else compile_


def cached(dispatcher: Any) -> bool:
    """Whether ``dispatcher`` is compiled in this process, or numba's cache holds it for this
    tree (its stamp includes :data:`SOURCES`): its next call then does not compile it."""
    if dispatcher.overloads:
        return True
    try:  # numba internals, as in kernel(): an index that is empty when missing or stale
        return bool(dispatcher._cache._cache_file._load_index())
    except AttributeError:  # compiled without a cache: every run compiles it
        return False
