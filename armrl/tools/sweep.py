"""Hyperparameter sweeps: ``armrl sweep SWEEP.toml``, on this machine or on Ray.

A sweep file names a base experiment and configuration, a grid and/or random
samples over any configuration key, the seeds and the metric to rank by::

    experiment = "ahc-pos"          # base experiment (a grid may sweep "experiment" too)
    metric = "final_successes"      # final_successes | final_steps | mean_successes | cycle_to_90
    seeds = 2                       # a count (seeds config.seed, +1, ...) or consecutive [0, 1]

    [config]                        # overrides of the experiment's preset, as ``armrl train``
    trials = 500
    cycles = 2

    [grid]                          # every combination of these values
    experiment = ["ahc-pos", "ahc-tor"]
    "agent.alpha" = [0.05, 0.1]

    [random]                        # ``samples`` draws per grid combination (Ray Tune style)
    "agent.gamma" = { low = 0.9, high = 0.99, log = false }

Instead of a ``[config]`` table, ``config = "PATH"`` names a config TOML file relative
to the sweep file: a run's ``config.toml`` as ``armrl train`` writes it, or a file of
overrides for ``armrl train --config``.  The file's ``experiment`` is then the base
experiment (the grid cannot sweep it) and its lanes ``seed``, ``seed + 1``, ... the
default seeds, so that a sweep with no grid reproduces the run.

Every grid point is one run directory, in the format of ``armrl train``, whose
lanes are the seeds.  The ``local`` backend spreads points over processes; the
``ray`` backend runs each point as a chain of Ray tasks of one cycle each, every
task carrying the point's checkpoint in and out, so that nothing but Ray is
shared between the driver and the cluster's nodes and the driver's ``DIR`` holds
a checkpoint after every cycle.  Training is deterministic per seed, so both
backends write the same numbers.

The output directory holds ``sweep.json`` (the resolved points), one directory
``pNNN`` per point, ``sweep.csv`` (a row per point and seed), ``summary.md``
(points ranked by the metric, mean and spread over seeds) and ``sweep.png``.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import itertools
import json
import math
import os
import re
import signal
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from armrl.config import read_toml, to_table
from armrl.errors import ConfigError
from armrl.train.presets import EXPERIMENTS, TrainConfig, config_from_table

FORMAT_VERSION = 1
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
RAY_HINT = (
    "--backend ray needs Ray, an optional extra: pip install 'armrl[ray]' "
    "(or pip install 'ray[tune]>=2.9')"
)
RUN_FILES = ("checkpoint.npz", "metrics.csv", "agents.npz", "summary.json")


# -- the sweep file -----------------------------------------------------------------------------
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
        if key in ("experiment", "seed", "seeds", "scene", "urdf"):
            raise ConfigError(f"{where}: {key} cannot be sampled at random")
        out[key] = {"low": float(spec["low"]), "high": float(spec["high"]), "log": log}
    return out


def _resolve_path(value: Any, base: Path) -> Any:
    if isinstance(value, str) and value and not Path(value).is_absolute():
        return str((base / value).resolve())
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
            base[key] = _resolve_path(base[key], base_dir)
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

    grid = table.get("grid", {})
    if not isinstance(grid, dict):
        raise ConfigError(f"grid: expected a table, got {grid!r}")
    grid = _flatten(grid)
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"grid.{key}: expected a non-empty list of values, got {values!r}")
        if key in ("seed", "seeds"):
            raise ConfigError(f"grid.{key}: set the seeds with the top-level `seeds` key")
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
            value = _resolve_path(value, base_dir)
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


# -- metrics ------------------------------------------------------------------------------------
def seed_results(rows: list[dict], metric: str, trials: int) -> dict[int, dict[str, float]]:
    """Per seed: the sweep's ``metric``, ``final_successes`` and ``final_steps``."""
    by_seed: dict[int, list[dict]] = {}
    for row in rows:
        by_seed.setdefault(int(row["seed"]), []).append(row)
    out = {}
    for seed, seed_rows in sorted(by_seed.items()):
        seed_rows.sort(key=lambda r: r["cycle"])
        last = seed_rows[-1]
        values = {
            "final_successes": float(last["successes"]),
            "final_steps": float(last["mean_steps"]),
            "mean_successes": float(np.mean([r["successes"] for r in seed_rows])),
        }
        match = re.fullmatch(r"cycle_to_(\d+)", metric)
        if match:
            need = int(match.group(1)) / 100 * trials
            hits = [r["cycle"] for r in seed_rows if r["successes"] >= need]
            values[metric] = float(hits[0]) if hits else math.inf
        out[seed] = {
            k: values[k] for k in dict.fromkeys([metric, "final_successes", "final_steps"])
        }
    return out


def _finished(run: Path, config: TrainConfig) -> bool:
    """Whether ``run`` holds a complete run of ``config`` (summary and every metric row)."""
    from armrl.train.runs import read_metrics

    try:
        summary = json.loads((run / "summary.json").read_text())
        rows = read_metrics(run)
    except (OSError, ValueError):
        return False
    return summary.get("cycles") == config.cycles and len(rows) == config.cycles * config.seeds


# -- workers ------------------------------------------------------------------------------------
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


def _local_point(run: str, table: dict, pid: str) -> float:
    """Train one point to completion in ``run`` (resuming its checkpoint); its wall time."""
    from armrl.train.runs import train_run

    config = config_from_table(table)
    started = time.perf_counter()
    train_run(Path(run), config, lambda tr, rows: _say(_cycle_line(pid, tr, config.cycles)))
    return time.perf_counter() - started


def _die_with_driver(driver: int) -> None:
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


def _ray_cycle(table: dict, checkpoint: bytes | None, upto: int, pid: str = "") -> dict:
    """Ray task: train a point from its checkpoint (or from scratch) up to cycle ``upto``.

    Returns the run directory's files as bytes, so that the driver needs no file system
    shared with the node, and the new cycle's mean successes.
    """
    from armrl.train.runs import train_run

    config = config_from_table(table)
    with tempfile.TemporaryDirectory(prefix="armrl-sweep-") as tmp:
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


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


# -- the driver ---------------------------------------------------------------------------------
@dataclass
class _State:
    status: str = "pending"  # pending | done | failed
    error: str = ""
    results: dict[int, dict[str, float]] = dataclasses.field(default_factory=dict)
    skipped: bool = False


def _plan(sweep: Sweep) -> dict:
    return {
        "format_version": FORMAT_VERSION,
        "seeds": list(sweep.seeds),
        "keys": list(sweep.keys),
        "points": [
            {"id": p.id, "params": p.params, "config": to_table(p.config)} for p in sweep.points
        ],
    }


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
            if old.get(key) != mine[key]:
                raise ConfigError(
                    f"{plan_path}: this sweep's {key} differ from those of the sweep in {out}; "
                    "resume it with the sweep file it was started with, or use another --out"
                )
    out.mkdir(parents=True, exist_ok=True)
    plan |= {"sweep": str(sweep.path), "name": sweep.name}
    plan_path.write_text(json.dumps(plan, indent=2) + "\n")


def _mean(state: _State, metric: str) -> float:
    return float(np.mean([r[metric] for r in state.results.values()]))


def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        return f"{value:.0f}" if abs(value) >= 1000 else f"{value:.4g}"
    if isinstance(value, (list, dict)):
        return json.dumps(value)
    return str(value)


def _checkpoint_cycle(run: Path) -> int | None:
    """The cycle after which ``run/checkpoint.npz`` was written (None: no usable one)."""
    try:
        with np.load(run / "checkpoint.npz", allow_pickle=False) as data:
            return int(data["cycle"])
    except (OSError, ValueError, KeyError, EOFError):
        return None


def _csv_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, dict)):
        return json.dumps(value)
    return str(value)


class _Driver:
    """Bookkeeping shared by the backends: states, progress lines, outputs."""

    def __init__(self, sweep: Sweep, out: Path, log: Callable[[str], None]) -> None:
        self.sweep, self.out, self.log = sweep, out, log
        self.states = {p.id: _State() for p in sweep.points}
        self.slots = 1

    def run_dir(self, point: Point) -> Path:
        return self.out / point.id

    def label(self, point: Point) -> str:
        return " ".join(f"{k}={_fmt(v)}" for k, v in point.params.items()) or "(base)"

    def best(self) -> tuple[str, float] | None:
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
        states = self.states.values()
        done = sum(s.status == "done" for s in states)
        failed = sum(s.status == "failed" for s in states)
        pending = len(self.states) - done - failed
        best = self.best()
        running = min(running, self.slots)
        best_text = f"best {best[0]} {self.sweep.metric} {_fmt(best[1])}" if best else "best -"
        self.log(
            f"[{done}/{len(self.states)} done, {min(running, pending)} running, "
            f"{max(pending - running, 0)} queued, {failed} failed; {best_text}] "
            f"{point.id} {self.label(point)}: {what}"
        )

    def finish(self, point: Point, running: int, skipped: bool = False) -> None:
        from armrl.train.runs import read_metrics

        state = self.states[point.id]
        state.results = seed_results(
            read_metrics(self.run_dir(point)), self.sweep.metric, point.config.trials
        )
        state.status, state.error, state.skipped = "done", "", skipped
        (self.run_dir(point) / "error.txt").unlink(missing_ok=True)
        values = [r[self.sweep.metric] for r in state.results.values()]
        what = f"{self.sweep.metric} {_fmt(float(np.mean(values)))}"
        if len(values) > 1:
            what += f" ± {_fmt(float(np.std(values, ddof=1)))}"
        self.progress(point, ("already finished, " if skipped else "done, ") + what, running)
        self.write_csv()

    def fail(self, point: Point, exc: BaseException, running: int) -> None:
        cause = getattr(exc, "cause", None) or exc  # a RayTaskError wraps the task's exception
        short = f"{type(cause).__name__}: {cause}".splitlines()[0]
        state = self.states[point.id]
        state.status, state.error = "failed", short
        run = self.run_dir(point)
        run.mkdir(parents=True, exist_ok=True)
        (run / "error.txt").write_text("".join(traceback.format_exception(exc)))
        self.progress(point, f"FAILED: {short}", running)
        self.write_csv()

    # -- outputs ------------------------------------------------------------------------------
    def columns(self) -> list[str]:
        metrics = list(dict.fromkeys([self.sweep.metric, "final_successes", "final_steps"]))
        return ["point", *self.sweep.keys, "seed", "status", *metrics, "error"]

    def write_csv(self) -> None:
        cols = self.columns()
        metrics = cols[len(self.sweep.keys) + 3 : -1]
        tmp = self.out / "sweep.csv.tmp"
        with open(tmp, "w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(cols)
            for point in self.sweep.points:
                state = self.states[point.id]
                params = [_csv_value(point.params[k]) for k in self.sweep.keys]
                for seed in self.sweep.seeds:
                    res = state.results.get(seed)
                    values = [_csv_value(res[m]) if res else "" for m in metrics]
                    writer.writerow([point.id, *params, seed, state.status, *values, state.error])
        os.replace(tmp, self.out / "sweep.csv")

    def ranked(self) -> list[tuple[Point, dict]]:
        rows = []
        for point in self.sweep.points:
            state = self.states[point.id]
            if state.status != "done":
                continue
            stats = {}
            for m in dict.fromkeys([self.sweep.metric, "final_successes", "final_steps"]):
                v = np.array([r[m] for r in state.results.values()])
                finite = np.isfinite(v).all()
                stats[m] = {
                    "mean": float(v.mean()),
                    "std": float(v.std(ddof=1)) if len(v) > 1 and finite else 0.0,
                    "min": float(v.min()),
                    "max": float(v.max()),
                }
            rows.append((point, stats))
        sign = -1 if self.sweep.mode == "max" else 1
        rows.sort(key=lambda item: sign * item[1][self.sweep.metric]["mean"])
        return rows

    def write_summary(self) -> str:
        sweep, metric = self.sweep, self.sweep.metric
        ranked = self.ranked()
        n = len(sweep.seeds)
        lines = [
            f"# Sweep {sweep.name}",
            "",
            f"Ranked by {metric} ({'higher' if sweep.mode == 'max' else 'lower'} is better); "
            f"mean ± sample standard deviation [min, max] over {n} seed(s) "
            f"{sweep.seeds[0]}..{sweep.seeds[-1]}.",
            "",
        ]
        head = ["rank", "point", *sweep.keys, metric]
        extra = [m for m in ("final_successes", "final_steps") if m != metric]
        head += extra
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "|".join("---" for _ in head) + "|")
        for rank, (point, stats) in enumerate(ranked, 1):
            s = stats[metric]
            cells = [str(rank), point.id, *(_fmt(point.params[k]) for k in sweep.keys)]
            cells.append(
                f"{_fmt(s['mean'])} ± {_fmt(s['std'])} [{_fmt(s['min'])}, {_fmt(s['max'])}]"
            )
            cells += [_fmt(stats[m]["mean"]) for m in extra]
            lines.append("| " + " | ".join(cells) + " |")
        failed = [p for p in sweep.points if self.states[p.id].status == "failed"]
        pending = [p for p in sweep.points if self.states[p.id].status == "pending"]
        if failed:
            lines += ["", "Failed points (error in the point's error.txt):", ""]
            lines += [f"- {p.id} {self.label(p)}: {self.states[p.id].error}" for p in failed]
        if pending:
            lines += ["", "Not run: " + ", ".join(p.id for p in pending)]
        if metric.startswith("cycle_to_"):
            lines += ["", f"{metric} = inf: not reached within the cycles trained."]
        text = "\n".join(lines) + "\n"
        (self.out / "summary.md").write_text(text)
        return text

    def write_plot(self) -> Path | None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        ranked = self.ranked()
        if not ranked:
            return None
        sweep, metric = self.sweep, self.sweep.metric
        panels = 1 + len(sweep.keys)
        fig = Figure(figsize=(4.2 * panels, 3.6), layout="constrained")
        FigureCanvasAgg(fig)
        axes = fig.subplots(1, panels, squeeze=False)[0]
        ax = axes[0]
        means = [st[metric]["mean"] for _, st in ranked]
        stds = [st[metric]["std"] for _, st in ranked]
        x = np.arange(len(ranked))
        finite = np.isfinite(means)
        ax.bar(x[finite], np.array(means)[finite], yerr=np.array(stds)[finite], capsize=3)
        ax.set_xticks(x, [p.id for p, _ in ranked], rotation=60, fontsize=7)
        ax.set_title(f"points ranked by {metric}", fontsize=9)
        ax.set_ylabel(f"{metric} (mean ± sd over seeds)")
        for ax, key in zip(axes[1:], sweep.keys, strict=True):
            values = [p.params[key] for p, _ in ranked]
            numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
            if numeric:
                xs = np.array(values, dtype=float)
            else:
                labels = list(dict.fromkeys(_fmt(v) for v in values))
                xs = np.array([labels.index(_fmt(v)) for v in values], dtype=float)
                ax.set_xticks(range(len(labels)), labels, fontsize=8)
                ax.set_xlim(-0.5, len(labels) - 0.5)
            for (point, _), xv in zip(ranked, xs, strict=True):
                seeds = [r[metric] for r in self.states[point.id].results.values()]
                ax.scatter([xv] * len(seeds), seeds, s=10, color="0.6", zorder=1)
            ax.errorbar(xs, means, yerr=stds, fmt="o", color="C1", capsize=3, zorder=2)
            if key in sweep.log_keys:
                ax.set_xscale("log")
            ax.set_xlabel(key)
            ax.set_ylabel(metric)
        path = self.out / "sweep.png"
        fig.savefig(path, dpi=110)
        return path


def _todo(driver: _Driver, running: int) -> list[Point]:
    """Points to train; finished ones are recorded without rerunning them."""
    todo = []
    for point in driver.sweep.points:
        if _finished(driver.run_dir(point), point.config):
            driver.finish(point, running, skipped=True)
        else:
            todo.append(point)
    return todo


def _run_local(driver: _Driver, todo: list[Point], workers: int | None) -> None:
    from armrl.train.runs import write_config

    slots = max(1, min(len(todo), workers or os.cpu_count() or 1))
    driver.slots = slots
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
                _local_point(str(driver.run_dir(point)), to_table(point.config), point.id)
            except Exception as exc:  # noqa: BLE001 - recorded, the sweep goes on
                driver.fail(point, exc, len(todo) - k - 1)
            else:
                driver.finish(point, len(todo) - k - 1)
        return
    import multiprocessing

    pool = ProcessPoolExecutor(
        max_workers=slots,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_die_with_driver,
        initargs=(os.getpid(),),
    )
    try:
        futures = {
            pool.submit(_local_point, str(driver.run_dir(p)), to_table(p.config), p.id): p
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


def _run_ray(driver: _Driver, todo: list[Point], address: str | None, workers: int | None):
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
    task = ray.remote(num_cpus=1)(_ray_cycle)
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
) -> dict[str, _State]:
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
    driver = _Driver(sweep, out, log)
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
