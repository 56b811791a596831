"""What a sweep's worker processes run: a point to completion (the ``local`` backend's
process pool) or a point's next cycles as a Ray task (the ``ray`` backend)."""

from __future__ import annotations

import dataclasses
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from armrl.train.presets import config_from_table

RUN_FILES = ("checkpoint.npz", "metrics.csv", "agents.npz", "summary.json")


def _cycle_line(pid: str, trainer, cycles: int) -> str:
    rows = [r for r in trainer.rows if r["cycle"] == trainer.cycle]
    mean = np.mean([r["successes"] for r in rows])
    trials = trainer.config.trials
    return f"  {pid} cycle {trainer.cycle}/{cycles}  successes {mean:.1f}/{trials}"


def _say(line: str) -> None:
    """Print a worker's progress line; a closed stdout (``| head``) must not fail the point."""
    try:
        print(line, flush=True)
    except OSError:
        pass


def local_point(run: str, table: dict, pid: str, threads: int = 0) -> float:
    """Train one point to completion in ``run`` (resuming its checkpoint); its wall time.

    ``threads`` (> 0) caps this process's threads (:func:`armrl.sim.threads.capped`): the
    local backend's share of the cores per process, so that its processes never
    oversubscribe the machine.  Threads change no result, and the point's configuration
    keeps its own ``threads``."""
    from armrl.sim.threads import capped, cores
    from armrl.train.runs import train_run

    config = config_from_table(table)
    started = time.perf_counter()
    with capped(threads if threads > 0 else cores()):
        train_run(Path(run), config, lambda tr, rows: _say(_cycle_line(pid, tr, config.cycles)))
    return time.perf_counter() - started


def die_with_driver(driver: int) -> None:
    """Initializer of the local backend's workers: end each with the driver process.

    A worker that outlived a killed driver (``kill -9``) would go on training its point
    and writing its files while a resumed sweep trains the same point.  On Linux the
    kernel kills the worker when the driver dies (``prctl(PR_SET_PDEATHSIG)``); elsewhere
    a worker ends when its current point is done.

    Parameters
    ----------
    driver
        The driver's process id; a worker whose parent is already another process exits.
    """
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL)
    if os.getppid() != driver:
        os._exit(1)


def ray_cycle(table: dict, checkpoint: bytes | None, upto: int, pid: str = "") -> dict:
    """Ray task: train a point from its checkpoint (or from scratch) up to cycle ``upto``.

    Returns the run directory's files as bytes, so that the driver needs no file system
    shared with the node, and the new cycle's mean successes.  The task asks Ray for one
    CPU, so it trains on one thread (threads change no result).
    """
    from armrl.sim.threads import capped
    from armrl.train.runs import train_run

    config = config_from_table(table)
    with capped(1), tempfile.TemporaryDirectory(prefix="armrl-sweep-") as tmp:
        run = Path(tmp)
        if checkpoint is not None:
            (run / "checkpoint.npz").write_bytes(checkpoint)
        started = time.perf_counter()
        lines = []
        train_run(
            run,
            dataclasses.replace(config, cycles=upto),
            lambda tr, rows: lines.append(_cycle_line(pid, tr, config.cycles)),
        )
        wall = time.perf_counter() - started
        files = {name: (run / name).read_bytes() for name in RUN_FILES}
    return {"files": files, "wall": wall, "lines": lines}
