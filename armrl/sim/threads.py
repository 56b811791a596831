"""Lanes split over threads: how many threads a batch gets, and the pool that runs them.

Lanes are independent, so a batch cut into contiguous ranges of lanes, each stepped by
a kernel that releases the GIL (``nogil``) on a thread of its own with its own scratch
arrays, gives bit for bit the results of one thread (``tests/test_threads.py``).  A
thread costs a hand-over per kernel call, so a batch gets one thread per
``min_lanes`` lanes at most: one lane never pays for threads it cannot use.
"""

from __future__ import annotations

import contextlib
import functools
import os
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

T = TypeVar("T")


def cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


_CAP: list[int] = []  # the caps in force in this process (capped): the least holds


@contextlib.contextmanager
def capped(threads: int) -> Iterator[None]:
    """Within the block, cap every batch of this process at ``threads`` threads (a cap
    already in force and lower holds): a sweep's worker process takes its share of the
    cores so (:mod:`armrl.tools.sweep`).  The cap is the process's, for every thread."""
    _CAP.append(max(int(threads), 1))
    try:
        yield
    finally:
        _CAP.pop()


def resolve(threads: int) -> int:
    """``threads``, with 0 meaning every core (:func:`cores`), within the process's cap."""
    if threads < 0:
        raise ValueError(f"threads must be >= 0 (0: every core), got {threads}")
    count = cores() if threads == 0 else threads
    return min(count, *_CAP) if _CAP else count


def lane_ranges(batch: int, threads: int, min_lanes: int) -> list[tuple[int, int]]:
    """Contiguous ``(first, last)`` ranges of lanes, one per thread: at most ``threads``
    (0: every core), and none with fewer than ``min_lanes`` lanes (so a batch below
    ``2 * min_lanes`` stays on one thread)."""
    count = max(1, min(resolve(threads), batch // max(min_lanes, 1)))
    edges = [batch * k // count for k in range(count + 1)]
    return list(zip(edges[:-1], edges[1:], strict=True))


@functools.lru_cache(maxsize=8)
def _pool(workers: int) -> ThreadPoolExecutor:
    return ThreadPoolExecutor(max_workers=workers, thread_name_prefix="armrl-lanes")


def run_all(calls: list[Callable[[], T]]) -> list[T]:
    """Every call's result, the calls run on threads of a shared pool (the first on this
    thread); an exception in one is raised here after all have ended."""
    if len(calls) == 1:
        return [calls[0]()]
    futures = [_pool(len(calls) - 1).submit(call) for call in calls[1:]]
    results, error = [], None
    try:
        results.append(calls[0]())
    except BaseException as exc:  # wait for the others before raising
        error = exc
    for future in futures:
        try:
            results.append(future.result())
        except BaseException as exc:
            error = error or exc
    if error is not None:
        raise error
    return results
