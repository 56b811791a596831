"""Run directories: what ``armrl train`` writes and ``armrl evaluate`` reads.

A run directory holds

``config.toml``
    The fully resolved :class:`~armrl.train.presets.TrainConfig`.
``metrics.csv``
    One row per seed per cycle it trained (columns
    :data:`~armrl.train.trainer.METRIC_COLUMNS`; with a budget of env steps, ``steps``, a
    seed that reached it has no rows for the cycles after).
``summary.json``
    Final figures per seed (its last row's, and the cycles and env steps it trained),
    ``memory_bytes`` per agent, the training wall time (summed
    over the sessions of a resumed run) and steps per second over it.
``agents.npz``
    The learned agents of every lane (weights, eligibility queues, random streams),
    read back with ``allow_pickle=False``.
``checkpoint.npz``
    Everything needed to continue the run exactly (:mod:`armrl.train.checkpoint`).

Every file is written atomically (:func:`armrl.train.checkpoint.atomic_open`).  After each
cycle the checkpoint is written first, then ``metrics.csv`` and ``agents.npz``; the
checkpoint is the reference, and resuming rewrites the other two from it.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import time
import tomllib
import zipfile
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import tomli_w

from armrl.config import to_table
from armrl.errors import ConfigError
from armrl.learn.agents import make_agent
from armrl.model.scene import Scene, load_scene
from armrl.sim import sample_starts
from armrl.train.checkpoint import (
    NAME,
    CheckpointError,
    atomic_open,
    check_finite,
    restore_checkpoint,
    write_checkpoint,
)
from armrl.train.presets import TrainConfig, config_from_table
from armrl.train.trainer import METRIC_COLUMNS, Trainer

FORMAT_VERSION = 1
RUN_FILES = ("config.toml", "metrics.csv", "summary.json", "agents.npz", NAME)
# the names clear_run may delete: the run files and the temporary files of their atomic writes
RUN_FILE_NAMES = frozenset({*RUN_FILES, *(f"{name}.tmp" for name in RUN_FILES)})


def write_config(out: Path, config: TrainConfig) -> None:
    """Write ``config.toml`` atomically."""
    with atomic_open(out / "config.toml", "w") as fh:
        fh.write(tomli_w.dumps(to_table(config)))


def read_config(run: Path) -> TrainConfig:
    """Read a run's ``config.toml``.

    Raises
    ------
    ConfigError
        For a ``run`` that is missing, a file, or not an armrl run directory, and for a
        ``config.toml`` that does not parse or holds a bad configuration.
    """
    if not run.exists():
        raise ConfigError(f"{run}: no such run directory")
    if not run.is_dir():
        raise ConfigError(f"{run}: a file, not a run directory")
    path = run / "config.toml"
    try:
        table = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{run}: not a run directory (no config.toml)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    table.setdefault("preset", "paper")  # every run before the multi-link preset used it
    try:
        return config_from_table(table)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def write_metrics(out: Path, rows: list[dict], columns: tuple[str, ...] = METRIC_COLUMNS) -> None:
    """Write ``metrics.csv`` atomically (``columns``: a baseline's add its own)."""
    with atomic_open(out / "metrics.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        for row in rows:
            writer.writerow(
                {k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()}
            )


def read_metrics(run: Path) -> list[dict]:
    """Read ``metrics.csv`` (numbers parsed)."""
    with open(run / "metrics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    for row in rows:
        for key, value in row.items():
            if key != "experiment":
                row[key] = float(value) if "." in value or "e" in value else int(value)
    return rows


def write_agents(out: Path, trainer: Trainer) -> None:
    """Write ``agents.npz`` atomically."""
    arrays = {k: np.asarray(v) for k, v in trainer.agent.state().items()}
    arrays["seeds"] = trainer.seeds
    arrays["format_version"] = np.array(FORMAT_VERSION)
    arrays["kind"] = np.array(trainer.agent.kind)
    with atomic_open(out / "agents.npz") as fh:
        np.savez(fh, **arrays)


def load_agents(run: Path, config: TrainConfig, scene: Scene):
    """The learners saved in ``run/agents.npz``, rebuilt for ``config`` and ``scene``."""
    path = run / "agents.npz"
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise ConfigError(f"{path}: no saved agents") from None
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise ConfigError(
            f"{path}: truncated or corrupted ({type(exc).__name__}); train the run again "
            "with armrl train --force"
        ) from None
    version = int(arrays.get("format_version", -1))
    if version != FORMAT_VERSION:
        raise ConfigError(f"{path}: format version {version}, expected {FORMAT_VERSION}")
    if str(arrays.get("kind")) != config.agent.kind:
        raise ConfigError(
            f"{path}: holds '{arrays.get('kind')}' agents, config says '{config.agent.kind}'"
        )
    arm = scene.arm
    agent = make_agent(config.agent, arm.lower, arm.upper, arrays["seeds"], arm.continuous)
    try:
        agent.load_state(arrays)
    except (KeyError, ValueError) as exc:
        raise ConfigError(f"{path}: does not match the run's configuration: {exc}") from None
    return agent


def write_summary(out: Path, trainer: Trainer, wall: float) -> dict:
    """Write ``summary.json`` atomically and return it.

    ``wall`` is the run's training wall time summed over its sessions (the checkpoint
    carries it across a resume); ``steps_per_second`` is ``total_steps / wall``, the speed
    of the whole run.  A cycle cut short by a kill counts neither its time nor its steps.
    """
    cfg = trainer.config
    last = {int(r["seed"]): r for r in trainer.last_rows()}
    cycles, steps = trainer.lane_totals()
    trained = {
        int(s): (int(c), int(n)) for s, c, n in zip(trainer.seeds, cycles, steps, strict=True)
    }
    summary = {
        "experiment": cfg.experiment,
        "cycles": trainer.cycle,
        "trials_per_cycle": cfg.trials,
        "seeds": [int(s) for s in trainer.seeds],
        "final": {
            str(s): {
                **{
                    k: last[s][k]
                    for k in ("successes", "mean_steps", "collisions", "joint_limits", "timeouts")
                },
                "cycles": trained[s][0],
                "env_steps": trained[s][1],
            }
            for s in last
        },
        "memory_bytes": trainer.agent.memory_bytes,
        "wall_seconds": round(wall, 3),
        "steps_per_second": round(trainer.total_steps / wall, 1) if wall > 0 else None,
        "total_steps": trainer.total_steps,
        "config": dataclasses.asdict(cfg),
        "resolved": _resolved(trainer),
    }
    with atomic_open(out / "summary.json", "w") as fh:
        fh.write(json.dumps(summary, indent=2))
    return summary


def _resolved(trainer: Trainer) -> dict:
    """What the configuration leaves to defaults, as the learners use it: the step sizes
    per CMAC weight (Table 1's divided by the tilings), the bounds on sigma (AHC), the
    CMAC's layout, whether it is hashed and how full its tables are."""
    agent, cfg = trainer.agent, trainer.config.agent
    blocks = agent.coder.blocks
    alpha, beta = agent.step_sizes if cfg.kind == "ahc" else (None, agent.step_size)
    out = {
        "beta_per_weight": beta,
        "tilings": agent.coder.tilings,
        "hashed": bool(agent.coder.hashed),
        # the share of the weights learning has moved, mean over tilings, per lane
        "table_fill": [round(float(f), 4) for f in agent.fill().mean(axis=1)],
        "weights_per_tiling": (
            int(blocks[0]) if (blocks == blocks[0]).all() else [int(b) for b in blocks]
        ),
    }
    if cfg.kind == "ahc":
        out["alpha_per_weight"] = alpha
        out["sigma_bounds"] = list(cfg.sigma_bounds)
    return out


def load_run(run: Path) -> tuple[TrainConfig, Scene, object]:
    """``(config, scene, agents)`` of a finished run directory."""
    config = read_config(run)
    scene = load_scene(
        config.scene or None, urdf=config.urdf or None, package_dirs=config.package_dirs
    )
    return config, scene, load_agents(run, config, scene)


def make_trainer(config: TrainConfig) -> Trainer:
    """A new :class:`~armrl.train.trainer.Trainer`, after checking that its scene has valid
    random starts.

    Raises
    ------
    armrl.SceneError
        If no collision-free start away from the destination is found (obstacles that
        fill the workspace).  The check draws from a generator of its own, so the run's
        random streams are untouched.
    """
    trainer = Trainer(config)
    sample_starts(trainer.sim, np.random.default_rng(0), 1)
    return trainer


def resume_run(out: Path, config: TrainConfig) -> tuple[Trainer, float]:
    """The trainer of run directory ``out`` at its last checkpoint, and the run's training
    wall time up to it; ``config.toml`` is (re)written with ``config``.

    With a ``checkpoint.npz`` the run is restored from it
    (:func:`armrl.train.checkpoint.restore_checkpoint`, which refuses a checkpoint of another
    configuration), and ``metrics.csv`` and ``agents.npz`` are rewritten from it: a kill
    after a cycle's checkpoint but before those files left them a cycle behind.  Without
    one, the run was stopped before its first cycle ended and starts from cycle 0, exactly
    as a new run.

    Raises
    ------
    armrl.train.checkpoint.CheckpointError
        For an unusable checkpoint, or none beside a ``metrics.csv`` or ``agents.npz``
        (it was lost: those files are never written before it).
    armrl.ConfigError
        If ``config.cycles`` is below the cycles the checkpoint has already trained.
    """
    trainer = make_trainer(config)
    if not (out / NAME).exists():
        kept = [name for name in ("metrics.csv", "agents.npz") if (out / name).exists()]
        if kept:
            raise CheckpointError(
                f"{out / NAME}: missing beside {' and '.join(kept)}: the checkpoint was lost, "
                "so the run cannot be resumed (start it over with armrl train --force)"
            )
        write_config(out, config)
        return trainer, 0.0
    wall = restore_checkpoint(out, trainer)
    if config.cycles < trainer.cycle:
        raise ConfigError(
            f"cycles: {config.cycles} is fewer than the {trainer.cycle} cycles that "
            f"{out / NAME} has already trained"
        )
    write_config(out, config)
    write_metrics(out, trainer.rows)
    write_agents(out, trainer)
    return trainer, wall


def save_cycle(out: Path, trainer: Trainer, wall: float) -> None:
    """After a cycle: check the weights are finite, then write the checkpoint (with the
    run's training wall time ``wall``), ``metrics.csv`` and ``agents.npz``.

    Raises
    ------
    armrl.TrainingError
        For non-finite weights, before anything is written (the last good checkpoint stays).
    """
    check_finite(trainer, out)
    write_checkpoint(out, trainer, wall)
    write_metrics(out, trainer.rows)
    write_agents(out, trainer)


def plain_file(p: Path) -> bool:
    """Whether ``p`` is a file and not a link (``--force`` never follows one out of the
    folder it clears)."""
    return p.is_file() and not p.is_symlink()


def foreign_entries(folder: Path, allowed: Iterable[Path] = ()) -> list[str]:
    """The names of the entries of ``folder`` that are neither armrl's run files (plain
    files, never links, named in :data:`RUN_FILE_NAMES`) nor among ``allowed``: what
    ``--force`` must not delete."""
    allowed = set(allowed)
    return sorted(
        p.name
        for p in folder.iterdir()
        if p not in allowed and not (p.name in RUN_FILE_NAMES and plain_file(p))
    )


def check_clearable(out: Path, allowed: Iterable[Path] = ()) -> None:
    """Refuse to clear ``out`` if it holds anything but run files and ``allowed``.

    Raises
    ------
    armrl.ConfigError
        Naming the unexpected entries (:func:`foreign_entries`).
    """
    foreign = foreign_entries(out, allowed)
    if foreign:
        raise ConfigError(
            f"--force: {out} does not look like an armrl run directory; it also holds "
            f"{', '.join(foreign)}. Nothing was deleted; choose another --out"
        )


def clear_run(out: Path, also: Iterable[Path] = ()) -> None:
    """Delete the run in ``out`` (``armrl train --force``) and the files ``also``, refusing
    a directory that holds anything else (:func:`check_clearable`: nothing is deleted then).
    """
    check_clearable(out, also)
    for path in sorted(out.iterdir()):
        path.unlink()


def train_run(
    out: Path,
    config: TrainConfig,
    on_cycle=None,
) -> dict:
    """Train the run directory ``out`` to ``config.cycles`` cycles (or its budget of env
    steps, ``config.steps``); return its summary.

    The directory is created if needed.  Training resumes from its checkpoint exactly, or
    starts from cycle 0 if it has none (:func:`resume_run`).  After every cycle the
    checkpoint, ``metrics.csv`` and ``agents.npz`` are written (:func:`save_cycle`), as by
    ``armrl train``; ``summary.json`` is written at the end.

    Parameters
    ----------
    out
        The run directory.
    config
        The run's configuration (written to ``config.toml``).
    on_cycle
        Called as ``on_cycle(trainer, rows)`` after every cycle's files are written.

    Returns
    -------
    dict
        The summary written to ``summary.json``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    trainer, wall = resume_run(out, config)
    started = time.perf_counter()
    while not trainer.finished:
        rows = trainer.run_cycle()
        save_cycle(out, trainer, wall + time.perf_counter() - started)
        if on_cycle is not None:
            on_cycle(trainer, rows)
    return write_summary(out, trainer, wall + time.perf_counter() - started)
