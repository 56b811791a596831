"""Run directories: what ``armrl train`` writes and ``armrl evaluate`` reads.

A run directory holds

``config.toml``
    The fully resolved :class:`~armrl.experiment.TrainConfig`.
``metrics.csv``
    One row per seed per cycle (columns :data:`~armrl.experiment.METRIC_COLUMNS`).
``summary.json``
    Final figures per seed, ``memory_bytes`` per agent, wall time, steps per second.
``agents.npz``
    The learned agents of every lane (weights, eligibility queues, random streams),
    read back with ``allow_pickle=False``.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import tomllib
from pathlib import Path

import numpy as np
import tomli_w

from armrl.agents import make_agent
from armrl.config import to_table
from armrl.errors import ConfigError
from armrl.experiment import METRIC_COLUMNS, TrainConfig, Trainer, config_from_table
from armrl.scene import Scene, load_scene

FORMAT_VERSION = 1


def write_config(out: Path, config: TrainConfig) -> None:
    """Write ``config.toml``."""
    (out / "config.toml").write_text(tomli_w.dumps(to_table(config)))


def read_config(run: Path) -> TrainConfig:
    """Read a run's ``config.toml``."""
    path = run / "config.toml"
    try:
        table = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: not a run directory (no config.toml)") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    try:
        return config_from_table(table)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def write_metrics(out: Path, rows: list[dict]) -> None:
    """Write ``metrics.csv`` atomically (temporary file, flushed, renamed)."""
    tmp = out / "metrics.csv.tmp"
    with open(tmp, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=METRIC_COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow(
                {k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()}
            )
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, out / "metrics.csv")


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
    """Write ``agents.npz`` atomically (temporary file, flushed, renamed)."""
    arrays = {k: np.asarray(v) for k, v in trainer.agent.state().items()}
    arrays["seeds"] = trainer.seeds
    arrays["format_version"] = np.array(FORMAT_VERSION)
    arrays["kind"] = np.array(trainer.agent.kind)
    tmp = out / "agents.npz.tmp"
    with open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, out / "agents.npz")


def load_agents(run: Path, config: TrainConfig, scene: Scene):
    """The learners saved in ``run/agents.npz``, rebuilt for ``config`` and ``scene``."""
    path = run / "agents.npz"
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise ConfigError(f"{path}: no saved agents") from None
    except (ValueError, OSError) as exc:
        raise ConfigError(f"{path}: unreadable: {exc}") from None
    version = int(arrays.get("format_version", -1))
    if version != FORMAT_VERSION:
        raise ConfigError(f"{path}: format version {version}, expected {FORMAT_VERSION}")
    if str(arrays.get("kind")) != config.agent.kind:
        raise ConfigError(
            f"{path}: holds '{arrays.get('kind')}' agents, config says '{config.agent.kind}'"
        )
    arm = scene.arm
    agent = make_agent(config.agent, arm.lower, arm.upper, arrays["seeds"])
    try:
        agent.load_state(arrays)
    except (KeyError, ValueError) as exc:
        raise ConfigError(f"{path}: does not match the run's configuration: {exc}") from None
    return agent


def write_summary(out: Path, trainer: Trainer, wall: float) -> dict:
    """Write ``summary.json`` and return it."""
    cfg = trainer.config
    last = {int(r["seed"]): r for r in trainer.rows if r["cycle"] == trainer.cycle}
    summary = {
        "experiment": cfg.experiment,
        "cycles": trainer.cycle,
        "trials_per_cycle": cfg.trials,
        "seeds": [int(s) for s in trainer.seeds],
        "final": {
            str(s): {
                k: last[s][k]
                for k in ("successes", "mean_steps", "collisions", "joint_limits", "timeouts")
            }
            for s in last
        },
        "memory_bytes": trainer.agent.memory_bytes,
        "wall_seconds": round(wall, 3),
        "steps_per_second": round(trainer.total_steps / wall, 1) if wall > 0 else None,
        "total_steps": trainer.total_steps,
        "config": dataclasses.asdict(cfg),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def load_run(run: Path) -> tuple[TrainConfig, Scene, object]:
    """``(config, scene, agents)`` of a finished run directory."""
    config = read_config(run)
    scene = load_scene(config.scene or None, urdf=config.urdf or None)
    return config, scene, load_agents(run, config, scene)


def train_run(
    out: Path,
    config: TrainConfig,
    on_cycle=None,
) -> dict:
    """Train the run directory ``out`` to ``config.cycles`` cycles; return its summary.

    The directory is created if needed.  If it holds a ``checkpoint.npz`` training
    resumes from it exactly (:func:`armrl.checkpoint.restore_checkpoint`, which refuses a
    checkpoint of another configuration); otherwise it starts from cycle 0.  After every
    cycle the checkpoint, ``metrics.csv`` and ``agents.npz`` are written, as by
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
    import time

    from armrl.checkpoint import NAME, check_finite, restore_checkpoint, write_checkpoint

    out = Path(out)
    trainer = Trainer(config)
    out.mkdir(parents=True, exist_ok=True)
    if (out / NAME).exists():
        restore_checkpoint(out, trainer)
    write_config(out, config)
    started = time.perf_counter()
    while trainer.cycle < config.cycles:
        rows = trainer.run_cycle()
        check_finite(trainer, out)
        write_checkpoint(out, trainer)
        write_metrics(out, trainer.rows)
        write_agents(out, trainer)
        if on_cycle is not None:
            on_cycle(trainer, rows)
    return write_summary(out, trainer, time.perf_counter() - started)
