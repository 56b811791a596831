"""The training session of ``armrl train``, top to bottom.

A session reads like this file, in order:

1. :class:`TrainOptions` holds what the command was given, as plain values.
2. :func:`train_config` assembles a new run's configuration: the experiment's preset,
   then the ``--config`` file, the options that set a key (``--trials`` ...), and the
   ``--set KEY=VALUE`` assignments (:func:`apply_override`), later ones winning.
3. :func:`start_run` makes the run directory of a new run, or resumes one from its
   checkpoint; a resumed run keeps its own ``config.toml`` (:data:`RESUME_FIXED`).
4. :func:`run_session` trains cycle after cycle: a :class:`ProgressLine` on the terminal
   while a cycle runs, a checkpoint and a line of figures after it, the summary at the end.
   SIGINT and SIGTERM (:class:`StopRequests`) stop it between two control steps, keeping
   the last checkpoint, and it says how to resume.

The live view of ``armrl train --view`` belongs to :mod:`armrl.viz`, a higher layer; the
command line hands :func:`run_session` a function that opens one (:class:`LiveView`).
"""

from __future__ import annotations

import dataclasses
import signal
import sys
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

import numpy as np

from armrl.config import read_toml, to_table
from armrl.errors import ConfigError
from armrl.model.data import resolve
from armrl.train.presets import TrainConfig, config_from_table
from armrl.train.runs import (
    RUN_FILES,
    clear_run,
    make_trainer,
    read_config,
    resume_run,
    save_cycle,
    write_config,
    write_summary,
)
from armrl.train.trainer import COMPILE_NOTICE, Trainer, default_out

PROGRESS_STEPS = 2000  # control steps between two updates of the progress line


# -- what the command was given -----------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class TrainOptions:
    """The options of ``armrl train``, as given (``None`` or ``False``: not given).

    Attributes
    ----------
    experiment
        One of :data:`armrl.train.presets.EXPERIMENTS`, for a new run.
    resume
        The run directory to continue (``--resume``).
    cycles, steps, trials, seeds, seed, threads
        Values of the config keys of the same names (:data:`CONFIG_OPTIONS`).
    scene, urdf
        Files that replace the preset's scene and arm.
    package_dir
        Folders of the URDF's ``package://`` packages (``--package-dir``), recorded in the
        run's ``package_dirs`` as absolute paths.
    config
        A TOML file of overrides of the experiment's preset.
    table1
        Table 1's parameters, without armrl's deviations.
    set
        ``KEY=VALUE`` assignments (``--set``), applied in order.
    out
        The run directory of a new run (default ``runs/EXPERIMENT-TIMESTAMP``).
    force
        Overwrite the run in ``out``.
    """

    experiment: str | None = None
    resume: str | Path | None = None
    cycles: int | None = None
    steps: int | None = None
    trials: int | None = None
    seeds: int | None = None
    seed: int | None = None
    threads: int | None = None
    scene: str | Path | None = None
    urdf: str | Path | None = None
    package_dir: list[str] | None = None
    config: str | Path | None = None
    table1: bool = False
    set: list[str] | None = None
    out: str | Path | None = None
    force: bool = False


# -- the configuration of a new run -------------------------------------------------------------
# the options of `armrl train` that set the config key of their name
CONFIG_OPTIONS = ("cycles", "steps", "trials", "seeds", "seed", "threads")


def apply_override(table: dict, assignment: str) -> None:
    """Apply one ``--set`` assignment to a config table, in place.

    Parameters
    ----------
    table
        The config table (nested dicts, as read from TOML).
    assignment
        ``key.sub=value``; the value is parsed as TOML, else taken as a string.

    Raises
    ------
    armrl.ConfigError
        For an assignment without ``=`` or key, or a key path through a value that is not
        a table.
    """
    key, sep, raw = assignment.partition("=")
    if not sep or not key:
        raise ConfigError(f"--set {assignment!r}: expected KEY=VALUE")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    parts = key.split(".")
    node = table
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(f"--set {assignment!r}: {part} is not a table")
    node[parts[-1]] = value


def train_config(options: TrainOptions) -> TrainConfig:
    """The configuration of a new run: ``options.experiment``'s preset, overridden by the
    ``--config`` file, then the options that set a key, then the ``--set`` assignments.

    Raises
    ------
    armrl.ConfigError
        For an unreadable config file, a bad assignment, or an invalid key or value.
    """
    table = read_toml(Path(options.config)) if options.config else {}
    for name in CONFIG_OPTIONS:
        if getattr(options, name) is not None:
            table[name] = getattr(options, name)
    for name, kind in (("scene", "scenes"), ("urdf", "urdf")):  # relative to here: resolved
        if getattr(options, name):  # a packaged arm or scene may be named
            table[name] = str(resolve(kind, getattr(options, name)).resolve())
    if options.package_dir:  # so that evaluate, view and --resume find them from anywhere
        table["package_dirs"] = [str(Path(folder).resolve()) for folder in options.package_dir]
    for assignment in options.set or []:
        apply_override(table, assignment)
    return config_from_table(table, options.experiment, table1=options.table1)


# -- a new run, or a resumed one ----------------------------------------------------------------
# options of `armrl train` that a resumed run takes from its config.toml instead
RESUME_FIXED = {
    "experiment": "EXPERIMENT",
    "trials": "--trials",
    "seeds": "--seeds",
    "seed": "--seed",
    "scene": "--scene",
    "urdf": "--urdf",
    "package_dir": "--package-dir",
    "config": "--config",
    "table1": "--table1",
    "set": "--set",
    "out": "--out",
    "force": "--force",
}


def start_run(options: TrainOptions) -> tuple[Trainer, Path, float]:
    """Start the run of ``armrl train``: a new one, or one resumed from its checkpoint (from
    cycle 0 if it was stopped before one); print which.

    Returns
    -------
    trainer, out, wall
        The trainer, the run directory and the run's training wall time so far.

    Raises
    ------
    armrl.ConfigError
        For options that :data:`RESUME_FIXED` rules out with ``resume``, no experiment
        for a new run, a bad configuration, or an ``out`` that is not a directory or
        already holds a run (without ``force``).
    armrl.train.checkpoint.CheckpointError
        For a run that cannot be resumed (:func:`armrl.train.runs.resume_run`).
    """
    if options.resume:
        given = [
            option
            for name, option in RESUME_FIXED.items()
            if getattr(options, name) is not None and getattr(options, name) is not False
        ]
        if given:
            raise ConfigError(
                f"--resume continues {options.resume} with its own config.toml: "
                f"{', '.join(given)} cannot be given with it (only --cycles and --steps, to "
                "train on past the planned budget, --threads, which changes no result, and "
                "--view)"
            )
        out = Path(options.resume)
        config = read_config(out)
        # --cycles and --steps train on past the planned budget; --threads splits the lanes
        # otherwise, with the same results: validated as the config.toml they are written to
        table = to_table(config)
        for name in ("cycles", "steps", "threads"):
            if getattr(options, name) is not None:
                table[name] = getattr(options, name)
        config = config_from_table(table)
        trainer, wall = resume_run(out, config)
        if trainer.cycle:
            print(f"armrl train: resuming {out} after cycle {trainer.cycle} of {config.cycles}")
        else:
            print(f"armrl train: {out} stopped before its first checkpoint; starting at cycle 0")
        return trainer, out, wall
    if options.experiment is None:
        raise ConfigError("armrl train: name an EXPERIMENT, or --resume a run directory")
    config = train_config(options)
    out = Path(options.out) if options.out else default_out(config.experiment)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a directory")
    holds_run = any((out / name).exists() for name in RUN_FILES)
    if holds_run and not options.force:
        raise ConfigError(
            f"{out} already holds a run; use --resume to continue it or --force to overwrite it"
        )
    if out.is_dir() and not holds_run and any(out.iterdir()):
        raise ConfigError(
            f"--out {out}: holds files that are not an armrl run; name a new or empty folder"
        )
    trainer = make_trainer(config)
    if options.force and out.exists():
        clear_run(out)
    out.mkdir(parents=True, exist_ok=True)
    write_config(out, config)
    until = f", each seed until {config.steps} env steps" if config.steps else ""
    print(
        f"armrl train {config.experiment}: {config.seeds} seed(s) x {config.cycles} cycle(s) "
        f"x {config.trials} trials{until} -> {out}"
    )
    return trainer, out, 0.0


# -- while a cycle runs -------------------------------------------------------------------------
class ProgressLine:
    """A progress line on a terminal: cycle, trials, successes so far, steps per second.

    An instance is an ``on_step(trials, successes)`` for ``trainer.run_cycle(on_step,
    every)``: one call per ``every`` control steps.  It redraws the line at most five times
    a second, and only when stderr is a terminal.

    Parameters
    ----------
    trainer
        The trainer whose cycle runs.
    started
        When the session's training started (``time.perf_counter``).
    every
        Control steps between two calls.
    check
        Called first, at every call (e.g. :meth:`StopRequests.check`).
    show_rate
        Show the steps per second; they are right only when calls come every ``every``
        steps, i.e. not with a live view, which changes the calls' spacing.
    """

    def __init__(
        self,
        trainer: Trainer,
        started: float,
        every: int = 1,
        check: Callable[[], None] | None = None,
        show_rate: bool = True,
    ) -> None:
        self.trainer, self.started, self.every = trainer, started, every
        self.check, self.show_rate = check, show_rate
        totals = trainer.lane_totals()
        training = trainer.training(totals)  # the lanes that train in this cycle
        self.lanes = int(training.sum())
        self.cycle = int(totals[0][training].max(initial=0)) + 1
        self.total = trainer.config.trials * self.lanes
        self.steps = trainer.total_steps  # before this cycle
        self.calls = 0
        self.shown = 0.0  # when the line was last drawn

    def __call__(self, trials: int, successes: int) -> None:
        if self.check is not None:
            self.check()
        self.calls += 1
        now = time.perf_counter()
        if now - self.shown < 0.2 or not sys.stderr.isatty():
            return
        self.shown = now
        cfg = self.trainer.config
        rate = ""
        if self.show_rate:
            steps = self.steps + self.calls * self.every * self.lanes
            rate = f"  {steps / max(now - self.started, 1e-9):9.0f} steps/s"
        sys.stderr.write(
            f"\rcycle {self.cycle}/{cfg.cycles}  trials {trials}/{self.total}  "
            f"successes {successes}{rate}"
        )
        sys.stderr.flush()

    @staticmethod
    def clear() -> None:
        """Erase the line (on a terminal), before other output."""
        if sys.stderr.isatty():
            sys.stderr.write("\r" + " " * 90 + "\r")


class Terminated(KeyboardInterrupt):
    """SIGTERM, turned into an exception so that training stops between two steps."""


class StopRequests:
    """SIGINT and SIGTERM handlers that only take note; :meth:`check` raises later, from
    the training loop's callback, at a point where stopping is safe (a signal raised
    inside numba's dispatch machinery can leave the process in a broken state).

    Attributes
    ----------
    signal
        The last signal noted, or ``None``.
    """

    def __init__(self) -> None:
        self.signal: int | None = None
        self._previous: dict[int, object] = {}

    def install(self) -> None:
        """Take over SIGINT and SIGTERM."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._note)

    def restore(self) -> None:
        """Give SIGINT and SIGTERM back to their previous handlers."""
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    def _note(self, signum, frame) -> None:
        self.signal = signum

    def check(self) -> None:
        """Raise :class:`Terminated` after a SIGTERM, ``KeyboardInterrupt`` after a SIGINT.

        Raises
        ------
        Terminated, KeyboardInterrupt
            If a signal was noted.
        """
        if self.signal == signal.SIGTERM:
            raise Terminated()
        if self.signal == signal.SIGINT:
            raise KeyboardInterrupt()


class LiveView(Protocol):
    """A live view of training (:class:`armrl.viz.live.TrainingView`)."""

    def callback(self, then: Callable[[int, int], None] | None = None) -> Callable[[int, int], int]:
        """An ``on_step`` for ``run_cycle(on_step, every=1)`` that calls ``then`` first."""

    def follow(self, training: np.ndarray) -> int | None:
        """Before a cycle: switch to a lane of ``training`` if the one shown sits it out;
        the new lane, or ``None``."""

    def close(self) -> None:
        """Stop the view."""


# -- the session --------------------------------------------------------------------------------
def run_session(
    trainer: Trainer,
    out: Path,
    wall: float,
    open_view: Callable[[Trainer], LiveView | None] | None = None,
) -> int:
    """Train ``trainer`` to its config's budget (every seed to ``cycles`` cycles or, with
    ``steps``, to that many env steps), as ``armrl train`` does; return the exit status.

    After every cycle the run's files are written (:func:`armrl.train.runs.save_cycle`) and a
    line of the cycle's figures (means over lanes) printed; at the end, ``summary.json``.
    SIGINT or SIGTERM stop training at the loop's next callback, within
    :data:`PROGRESS_STEPS` control steps (a cycle stopped midway is lost, the checkpoint of
    the one before is kept) or, after a cycle's last step, once the cycle is saved.

    Parameters
    ----------
    trainer, out, wall
        As returned by :func:`start_run`.
    open_view
        Opens a live view of the trainer (or returns ``None`` if it cannot); the session
        closes it at the end.

    Returns
    -------
    int
        0 when every seed has trained its budget, 130 after SIGINT, 143 after SIGTERM.

    Raises
    ------
    armrl.TrainingError
        For non-finite weights (the last good checkpoint is kept).
    """
    config = trainer.config
    stops = StopRequests()
    stops.install()
    view = None
    in_cycle = False
    try:
        if open_view is not None:
            view = open_view(trainer)
        if trainer.compiling():
            notice = COMPILE_NOTICE.format(kind=trainer.agent.kind.upper())
            print(f"armrl train: {notice}", file=sys.stderr, flush=True)
        started = time.perf_counter()
        steps_before = trainer.total_steps
        while not trainer.finished:
            every = PROGRESS_STEPS if view is None else 1  # the live view says when it wants
            lane = None if view is None else view.follow(trainer.training())
            if lane is not None:
                print(f"viewer: now lane {lane} (seed {trainer.seeds[lane]}), live", flush=True)
            on_step = ProgressLine(trainer, started, every, stops.check, show_rate=view is None)
            in_cycle = True
            rows = trainer.run_cycle(on_step if view is None else view.callback(on_step), every)
            numbers = sorted({row["cycle"] for row in rows})  # seeds count their own cycles
            cycle = (
                f"cycle {numbers[0]:4d}"
                if len(numbers) == 1
                else f"cycles {numbers[0]}-{numbers[-1]}"
            )
            save_cycle(out, trainer, wall + time.perf_counter() - started)
            in_cycle = False
            rate = (trainer.total_steps - steps_before) / (time.perf_counter() - started)
            mean = {k: np.mean([r[k] for r in rows]) for k in rows[0] if k != "experiment"}
            ProgressLine.clear()
            lanes = f"  ({len(rows)} of {config.seeds} seeds)" if len(rows) < config.seeds else ""
            print(
                f"{cycle}  successes {mean['successes']:8.1f}/{config.trials}  "
                f"steps/trial {mean['mean_steps']:6.2f}  collisions {mean['collisions']:7.1f}  "
                f"limits {mean['joint_limits']:7.1f}  V(start) {mean['v_start']:+.3f}  "
                f"{rate:9.0f} steps/s{lanes}",
                flush=True,
            )
            stops.check()  # a signal that came after the cycle's last step: the cycle is kept
    except KeyboardInterrupt as exc:
        name = "SIGTERM" if isinstance(exc, Terminated) else "SIGINT"
        when = f"during cycle {on_step.cycle}" if in_cycle else f"after cycle {trainer.cycle}"
        kept = (
            f"the checkpoint after cycle {trainer.cycle} is kept"
            if trainer.cycle
            else "no cycle had ended, so there is no checkpoint yet"
        )
        print(
            f"\narmrl train: stopped by {name} {when}; {kept}. Resume with:\n"
            f"  armrl train --resume {out}",
            file=sys.stderr,
        )
        return 143 if name == "SIGTERM" else 130
    finally:
        stops.restore()
        if view is not None:
            view.close()
    summary = write_summary(out, trainer, wall + time.perf_counter() - started)
    cycles, steps = trainer.lane_totals()
    short = [int(s) for s, n in zip(trainer.seeds, steps, strict=True) if n < config.steps]
    if short:  # a budget of steps that --cycles cut short
        print(
            f"armrl train: {len(short)} of {config.seeds} seed(s) ({', '.join(map(str, short))}) "
            f"ended at --cycles {config.cycles} short of --steps {config.steps}"
        )
    if trainer.total_steps == steps_before:
        budget, option = f"its {config.cycles} cycle(s)", "--cycles"
        if config.steps and not short:
            budget, option = f"its {config.steps} env steps a seed", "--steps"
        print(
            f"armrl train: {out} has done {budget}: nothing left to do (--resume with a "
            f"larger {option} trains on)"
        )
        return 0
    print(
        f"done in {summary['wall_seconds']:.1f} s, {summary['steps_per_second']:.0f} steps/s, "
        f"memory {summary['memory_bytes'] / 1024:.0f} KiB per agent; wrote {out}"
    )
    return 0
