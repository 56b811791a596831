"""Lanes split over threads: how many threads a batch gets, and the pool that runs them.

Lanes are independent, so a batch cut into contiguous ranges of lanes, each stepped by
a kernel that releases the GIL (``nogil``) on a thread of its own with its own scratch
arrays, gives bit for bit the results of one thread (``tests/test_threads.py``).  A
thread costs a hand-over per kernel call, so a batch gets one thread per
``min_lanes`` lanes at most: one lane never pays for threads it cannot use.  Where lanes
take unequal time (a trial's length varies), a batch is cut into more pieces than
threads, which take the next piece as they finish one (:func:`run_all`'s ``workers``).
"""

from __future__ import annotations

import contextlib
import functools
import os
import threading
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


def lane_ranges(
    batch: int, threads: int, min_lanes: int, per_thread: int = 1
) -> list[tuple[int, int]]:
    """Contiguous ``(first, last)`` ranges of lanes: at most ``per_thread`` per thread of
    ``threads`` (0: every core), and none with fewer than ``min_lanes`` lanes (so a batch
    below ``2 * min_lanes`` stays in one piece)."""
    count = max(1, min(resolve(threads) * per_thread, batch // max(min_lanes, 1)))
    edges = [batch * k // count for k in range(count + 1)]
    return list(zip(edges[:-1], edges[1:], strict=True))


@functools.lru_cache(maxsize=8)
def _pool(workers: int) -> ThreadPoolExecutor:
    return ThreadPoolExecutor(max_workers=workers, thread_name_prefix="armrl-lanes")


def run_all(calls: list[Callable[[], T]], workers: int = 0) -> list[T]:
    """Every call's result, the calls run on ``workers`` threads (0: one per call): this
    thread and those of a shared pool, each taking the next call as it finishes one.  An
    exception in one is raised here after all have ended."""
    workers = min(workers or len(calls), len(calls))
    if workers == 1:
        return [call() for call in calls]
    results: list = [None] * len(calls)
    errors: list[BaseException] = []
    queue = iter(range(len(calls)))
    lock = threading.Lock()

    def work() -> None:
        while True:
            with lock:
                k = next(queue, None)
            if k is None:
                return
            try:
                results[k] = calls[k]()
            except BaseException as exc:  # the others go on; raised when all have ended
                errors.append(exc)

    futures = [_pool(workers - 1).submit(work) for _ in range(workers - 1)]
    work()
    for future in futures:
        future.result()
    if errors:
        raise errors[0]
    return results
