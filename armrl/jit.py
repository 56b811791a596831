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

Importing this module also shortens the compile of those kernels (``docs/performance.md``,
"First run compiles"), without changing the code numba makes:

- :func:`pause_gc_while_compiling`: Python's cyclic garbage collector is paused during a
  compile, whose millions of short-lived IR objects made it run full collections over the
  whole heap (a quarter of the first reproduction's compile time);
- :func:`share_scope_copies`: numba's inliner copies an inlined function's IR block by
  block, and each block's copy copies the function's whole variable scope again
  (numba issues 8989 and 9204; numba-cuda 688), which made the fused kernels' compile
  quadratic in their size; the blocks of one copy now share one copy of the scope.
"""

from __future__ import annotations

import copy
import gc
import hashlib
import inspect
import re
import threading
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numba as nb
from numba.core import event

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


def cacheable(dispatcher: Any) -> bool:
    """Whether numba keeps ``dispatcher``'s compiled code in its cache on disk, where another
    process that compiles it leaves it for this one."""
    try:  # numba internals, as in kernel()
        dispatcher._cache._cache_file  # noqa: B018 (absent from numba's NullCache)
    except AttributeError:
        return False
    return True


def cached(dispatcher: Any) -> bool:
    """Whether ``dispatcher`` is compiled in this process, or numba's cache holds it for this
    tree (its stamp includes :data:`SOURCES`): its next call then does not compile it."""
    if dispatcher.overloads:
        return True
    try:  # numba internals, as in kernel(): an index that is empty when missing or stale
        return bool(dispatcher._cache._cache_file._load_index())
    except AttributeError:  # compiled without a cache: every run compiles it
        return False


class _PauseGC(event.Listener):
    """Pause the cyclic garbage collector for the outermost compile of each thread."""

    def __init__(self) -> None:
        self._local = threading.local()

    def on_start(self, ev: event.Event) -> None:
        depth = getattr(self._local, "depth", 0)
        if depth == 0:
            self._local.was_enabled = gc.isenabled()
            gc.disable()
        self._local.depth = depth + 1

    def on_end(self, ev: event.Event) -> None:
        self._local.depth -= 1
        if self._local.depth == 0 and self._local.was_enabled:
            gc.enable()


def pause_gc_while_compiling() -> None:
    """Pause Python's cyclic garbage collector while numba compiles (numba's event API).

    A compile creates millions of short-lived objects, so the collector ran full
    collections of the whole heap during it; their cycles are collected after it.
    """
    event.register("numba:compile", _PauseGC())


class _InlinerCopy:
    """The ``copy`` module as numba's inliner sees it: a block of the IR being copied is
    deep-copied with the memo of that IR's copy (see :func:`share_scope_copies`)."""

    def __init__(self) -> None:
        self.memos: list[dict[int, dict]] = []  # one per inline_ir call in progress

    def __getattr__(self, name: str) -> Any:
        return getattr(copy, name)

    def deepcopy(self, x: Any, memo: dict | None = None) -> Any:
        from numba.core import ir

        if memo is None and self.memos and isinstance(x, ir.Block):
            memo = self.memos[-1].setdefault(id(x.scope), {})
        return copy.deepcopy(x, memo)


def share_scope_copies() -> bool:
    """Let the blocks of one copy of an inlined function's IR share one copy of its scope.

    numba's ``InlineWorker.inline_ir`` copies the callee's IR twice per call site, each
    time with one ``copy.deepcopy`` per block; every ``Var`` refers to the function's
    scope, so each block's copy copied the whole scope again (4.1 million variables
    for one fused kernel).  Here the blocks copied by one ``inline_ir`` call that belong
    to the same scope share one deepcopy memo, so the copy is what one ``deepcopy`` of
    the whole IR makes: each object copied once, the blocks sharing one scope, as they
    did in the original.  ``inline_ir`` then renames the copied variables into the
    caller's scope and points every block at it, so nothing else sees the copies' scope.

    Applied only when numba's inliner has the expected form (its source copies block by
    block with ``copy.deepcopy``); otherwise nothing changes and the compile is slower.

    Returns
    -------
    bool
        Whether it applied.
    """
    try:
        from numba.core import inline_closurecall as icc

        worker = icc.InlineWorker
        source = inspect.getsource(worker.inline_ir)
    except (ImportError, AttributeError, OSError, TypeError):
        return False
    if isinstance(icc.copy, _InlinerCopy):
        return True
    if icc.copy is not copy or "copy.deepcopy(the_ir.blocks[block_label])" not in source:
        return False
    proxy = _InlinerCopy()
    inline_ir = worker.inline_ir

    def shared(self, *args: Any, **kwargs: Any) -> Any:
        proxy.memos.append({})
        try:
            return inline_ir(self, *args, **kwargs)
        finally:
            proxy.memos.pop()

    shared.__doc__, shared.__wrapped__ = inline_ir.__doc__, inline_ir
    icc.copy = proxy
    worker.inline_ir = shared
    return True


pause_gc_while_compiling()
SHARED_SCOPE_COPIES = share_scope_copies()
