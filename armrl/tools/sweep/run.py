"""Running a sweep: the driver's bookkeeping and progress lines, the ``local`` backend's
process pool and the ``ray`` backend's chains of one-cycle tasks, and ``armrl sweep``."""

from __future__ import annotations

import json
import os
import signal
import sys
import time
import traceback
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

import numpy as np

from armrl.config import to_table
from armrl.errors import ConfigError
from armrl.sim.threads import cores
from armrl.tools.sweep.results import Results, State, format_value, seed_results
from armrl.tools.sweep.spec import Point, Sweep, load_sweep
from armrl.tools.sweep.workers import die_with_driver, local_point, ray_cycle
from armrl.train.presets import TrainConfig

FORMAT_VERSION = 1
RAY_HINT = (
    "--backend ray needs Ray, an optional extra: pip install 'armrl[ray]' "
    "(or pip install 'ray[tune]>=2.9')"
)


def _finished(run: Path, config: TrainConfig) -> bool:
    """Whether ``run`` holds a complete run of ``config`` (summary and every metric row)."""
    from armrl.train.runs import read_metrics

    try:
        summary = json.loads((run / "summary.json").read_text())
        rows = read_metrics(run)
    except (OSError, ValueError):
        return False
    return summary.get("cycles") == config.cycles and len(rows) == config.cycles * config.seeds


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _plan(sweep: Sweep) -> dict:
    return {
        "format_version": FORMAT_VERSION,
        "seeds": list(sweep.seeds),
        "keys": list(sweep.keys),
        "points": [
            {"id": p.id, "params": p.params, "config": to_table(p.config)} for p in sweep.points
        ],
    }


def _without_threads(value: Any) -> Any:
    """A plan's points without their configs' ``threads``, which changes no result (and
    whose default was 1 before lanes were split over threads)."""
    if not isinstance(value, list):
        return value
    return [
        {**p, "config": {k: v for k, v in p["config"].items() if k != "threads"}}
        if isinstance(p, dict) and isinstance(p.get("config"), dict)
        else p
        for p in value
    ]


def _prepare_out(sweep: Sweep, out: Path, resume: bool) -> None:
    plan = _plan(sweep)
    plan_path = out / "sweep.json"
    if plan_path.exists():
        if not resume:
            raise ConfigError(
                f"{out} already holds a sweep; use --resume to continue it or another --out"
            )
        try:
            old = json.loads(plan_path.read_text())
        except ValueError as exc:
            raise ConfigError(f"{plan_path}: unreadable: {exc}") from None
        mine = json.loads(json.dumps(plan))
        for key in ("seeds", "points"):
            if _without_threads(old.get(key)) != _without_threads(mine[key]):
                raise ConfigError(
                    f"{plan_path}: this sweep's {key} differ from those of the sweep in {out}; "
                    "resume it with the sweep file it was started with, or use another --out"
                )
    out.mkdir(parents=True, exist_ok=True)
    plan |= {"sweep": str(sweep.path), "name": sweep.name}
    plan_path.write_text(json.dumps(plan, indent=2) + "\n")


def _mean(state: State, metric: str) -> float:
    return float(np.mean([r[metric] for r in state.results.values()]))


def _checkpoint_cycle(run: Path) -> int | None:
    """The cycle after which ``run/checkpoint.npz`` was written (None: no usable one)."""
    try:
        with np.load(run / "checkpoint.npz", allow_pickle=False) as data:
            return int(data["cycle"])
    except (OSError, ValueError, KeyError, EOFError):
        return None


class Driver(Results):
    """Bookkeeping shared by the backends: states, progress lines, outputs."""

    def __init__(self, sweep: Sweep, out: Path, log: Callable[[str], None]) -> None:
        super().__init__(sweep, out)
        self.log = log
        self.slots = 1

    def run_dir(self, point: Point) -> Path:
        """The point's run directory, in the format of ``armrl train``."""
        return self.out / point.id

    def best(self) -> tuple[str, float] | None:
        """The finished point with the best seed-mean metric and that mean (None: none)."""
        done = [
            (pid, _mean(s, self.sweep.metric))
            for pid, s in self.states.items()
            if s.status == "done"
        ]
        if not done:
            return None
        sign = -1 if self.sweep.mode == "max" else 1
        return min(done, key=lambda item: sign * item[1])

    def progress(self, point: Point, what: str, running: int) -> None:
        """Log a line: the counts of points done, running, queued and failed, the best
        point so far, and ``what`` happened to ``point``."""
        states = self.states.values()
        done = sum(s.status == "done" for s in states)
        failed = sum(s.status == "failed" for s in states)
        pending = len(self.states) - done - failed
        best = self.best()
        running = min(running, self.slots)
        best_text = (
            f"best {best[0]} {self.sweep.metric} {format_value(best[1])}" if best else "best -"
        )
        self.log(
            f"[{done}/{len(self.states)} done, {min(running, pending)} running, "
            f"{max(pending - running, 0)} queued, {failed} failed; {best_text}] "
            f"{point.id} {self.label(point)}: {what}"
        )

    def finish(self, point: Point, running: int, skipped: bool = False) -> None:
        """Record a finished point (``skipped``: finished by an earlier run) from its
        ``metrics.csv``; log it and rewrite ``sweep.csv``."""
        from armrl.train.runs import read_metrics

        state = self.states[point.id]
        state.results = seed_results(
            read_metrics(self.run_dir(point)), self.sweep.metric, point.config.trials
        )
        state.status, state.error, state.skipped = "done", "", skipped
        (self.run_dir(point) / "error.txt").unlink(missing_ok=True)
        values = [r[self.sweep.metric] for r in state.results.values()]
        what = f"{self.sweep.metric} {format_value(float(np.mean(values)))}"
        if len(values) > 1:
            what += f" ± {format_value(float(np.std(values, ddof=1)))}"
        self.progress(point, ("already finished, " if skipped else "done, ") + what, running)
        self.write_csv()

    def fail(self, point: Point, exc: BaseException, running: int) -> None:
        """Record a failed point (the traceback in its ``error.txt``); log it and rewrite
        ``sweep.csv``."""
        cause = getattr(exc, "cause", None) or exc  # a RayTaskError wraps the task's exception
        short = f"{type(cause).__name__}: {cause}".splitlines()[0]
        state = self.states[point.id]
        state.status, state.error = "failed", short
        run = self.run_dir(point)
        run.mkdir(parents=True, exist_ok=True)
        (run / "error.txt").write_text("".join(traceback.format_exception(exc)))
        self.progress(point, f"FAILED: {short}", running)
        self.write_csv()


def _todo(driver: Driver, running: int) -> list[Point]:
    """Points to train; finished ones are recorded without rerunning them."""
    todo = []
    for point in driver.sweep.points:
        if _finished(driver.run_dir(point), point.config):
            driver.finish(point, running, skipped=True)
        else:
            todo.append(point)
    return todo


def _run_local(driver: Driver, todo: list[Point], workers: int | None) -> None:
    from armrl.train.runs import write_config

    slots = max(1, min(len(todo), workers or cores()))
    driver.slots = slots
    share = max(1, cores() // slots)  # threads per process: slots x share <= the cores
    for point in todo:
        run = driver.run_dir(point)
        cycle = _checkpoint_cycle(run)
        state = "start" if cycle is None else f"resuming after cycle {cycle}"
        run.mkdir(parents=True, exist_ok=True)
        write_config(run, point.config)
        driver.log(f"  {point.id} {driver.label(point)}: {state}")
    if slots == 1:  # in this process: no start-up cost, easy to debug
        for k, point in enumerate(todo):
            try:
                local_point(str(driver.run_dir(point)), to_table(point.config), point.id, share)
            except Exception as exc:  # noqa: BLE001 - recorded, the sweep goes on
                driver.fail(point, exc, len(todo) - k - 1)
            else:
                driver.finish(point, len(todo) - k - 1)
        return
    import multiprocessing

    pool = ProcessPoolExecutor(
        max_workers=slots,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=die_with_driver,
        initargs=(os.getpid(),),
    )
    try:
        futures = {
            pool.submit(local_point, str(driver.run_dir(p)), to_table(p.config), p.id, share): p
            for p in todo
        }
        pending = set(futures)
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                point = futures[future]
                try:
                    future.result()
                except Exception as exc:  # noqa: BLE001 - recorded, the sweep goes on
                    driver.fail(point, exc, len(pending))
                else:
                    driver.finish(point, len(pending))
    except BaseException:
        for process in list(getattr(pool, "_processes", {}).values()):
            process.terminate()  # checkpoints are written atomically: killing is safe
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()


def _run_ray(driver: Driver, todo: list[Point], address: str | None, workers: int | None):
    import ray

    from armrl.train.runs import write_config

    started_here = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, logging_level="WARNING")
        else:
            ray.init(  # "local": a new instance, never a cluster found on this machine
                address="local",
                num_cpus=workers or os.cpu_count() or 1,
                include_dashboard=False,
                logging_level="WARNING",
            )
        started_here = True
    driver.slots = max(1, int(ray.cluster_resources().get("CPU", 1)))
    task = ray.remote(num_cpus=1)(ray_cycle)
    pending: dict[Any, tuple[Point, int]] = {}
    walls: dict[str, float] = {}

    def submit(point: Point, upto: int, checkpoint: bytes | None) -> None:
        ref = task.remote(to_table(point.config), checkpoint, upto, point.id)
        pending[ref] = (point, upto)

    try:
        for point in todo:
            run = driver.run_dir(point)
            run.mkdir(parents=True, exist_ok=True)
            write_config(run, point.config)
            checkpoint, cycle = None, 0
            if _checkpoint_cycle(run) is not None:
                cycle = _checkpoint_cycle(run)
                checkpoint = (run / "checkpoint.npz").read_bytes()
                driver.log(f"  {point.id} {driver.label(point)}: resuming after cycle {cycle}")
            else:
                driver.log(f"  {point.id} {driver.label(point)}: start")
            (run / "summary.json").unlink(missing_ok=True)
            submit(point, min(cycle + 1, point.config.cycles), checkpoint)
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            point, upto = pending.pop(ready[0])
            running = len({p.id for p, _ in pending.values()})
            try:
                result = ray.get(ready[0])
            except Exception as exc:  # noqa: BLE001 - recorded, the sweep goes on
                driver.fail(point, exc, running)
                continue
            run = driver.run_dir(point)
            walls[point.id] = walls.get(point.id, 0.0) + result["wall"]
            for name in ("checkpoint.npz", "metrics.csv", "agents.npz"):
                _write_atomic(run / name, result["files"][name])
            for line in result["lines"]:
                driver.log(line)
            if upto < point.config.cycles:
                submit(point, upto + 1, result["files"]["checkpoint.npz"])
                continue
            summary = json.loads(result["files"]["summary.json"])
            summary["wall_seconds"] = round(walls[point.id], 3)
            steps = summary["total_steps"]
            summary["steps_per_second"] = round(steps / walls[point.id], 1)
            _write_atomic(run / "summary.json", json.dumps(summary, indent=2).encode())
            driver.finish(point, running)
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    finally:
        if started_here:
            ray.shutdown()


def run_sweep(
    sweep: Sweep,
    out: Path | str,
    backend: str = "local",
    address: str | None = None,
    resume: bool = False,
    workers: int | None = None,
    log: Callable[[str], None] = print,
) -> dict[str, State]:
    """Run (or resume) a sweep into ``out``; return the state of every point.

    Parameters
    ----------
    sweep
        From :func:`load_sweep`.
    out
        The sweep's directory.
    backend
        ``local`` (processes on this machine) or ``ray``.
    address
        Ray's ``address`` (``auto``, ``HOST:6379``, ``ray://...``), with ``backend="ray"``
        only; ``None`` starts a local Ray instance (with ``workers`` CPUs, default all)
        unless Ray is already initialized.
    resume
        Continue the sweep already in ``out``: finished points are not rerun, unfinished
        ones resume from their checkpoints.
    workers
        Local processes (default ``min(points, os.cpu_count())``; 1 trains in this process).
    log
        Where progress lines go.

    Raises
    ------
    ConfigError
        An unknown ``backend``, an ``address`` without ``backend="ray"``, ``out`` holds
        another sweep, or holds one and ``resume`` is not set.
    ImportError
        ``backend="ray"`` without Ray installed.
    """
    if backend not in ("local", "ray"):
        raise ConfigError(f"--backend: must be 'local' or 'ray', got {backend!r}")
    if address is not None and backend != "ray":
        raise ConfigError(
            f"--address {address}: a Ray address needs --backend ray (the {backend} backend "
            "runs on this machine)"
        )
    if backend == "ray":
        import ray  # noqa: F401 - fail before touching ``out``
    out = Path(out)
    _prepare_out(sweep, out, resume)
    driver = Driver(sweep, out, log)
    log(
        f"armrl sweep {sweep.name}: {len(sweep.points)} point(s) x {len(sweep.seeds)} seed(s), "
        f"ranked by {sweep.metric} ({sweep.mode}), backend {backend} -> {out}"
    )
    todo = _todo(driver, 0)
    try:
        if todo and backend == "local":
            _run_local(driver, todo, workers)
        elif todo:
            _run_ray(driver, todo, address, workers)
    finally:
        driver.write_csv()
    text = driver.write_summary()
    driver.write_plot()
    log(text.rstrip())
    return driver.states


def cmd_sweep(args) -> int:
    """``armrl sweep``: exit 0 when every point finished, 1 if any failed, 2 on bad input."""
    sweep = load_sweep(args.sweep)
    if args.backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            print(f"armrl sweep: {RAY_HINT}", file=sys.stderr)
            return 2
    out = Path(args.out) if args.out else Path("runs") / f"sweep-{Path(args.sweep).stem}"

    def on_sigterm(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_sigterm)
    started = time.perf_counter()
    try:
        states = run_sweep(
            sweep,
            out,
            backend=args.backend,
            address=args.address,
            resume=args.resume,
            workers=args.workers,
            log=lambda line: print(line, flush=True),
        )
    except KeyboardInterrupt:
        print(
            f"\narmrl sweep: interrupted; finished points and per-cycle checkpoints are kept. "
            f"Resume with:\n  armrl sweep {args.sweep} --out {out} --resume"
            + (f" --backend {args.backend}" if args.backend != "local" else ""),
            file=sys.stderr,
        )
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
    failed = [pid for pid, s in states.items() if s.status == "failed"]
    print(f"wrote {out}/sweep.csv, summary.md, sweep.png in {time.perf_counter() - started:.1f} s")
    if failed:
        print(f"armrl sweep: {len(failed)} point(s) failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0
