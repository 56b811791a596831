"""Crash-safe checkpoints of a training run, and exact resume.

After every cycle ``armrl train`` writes ``checkpoint.npz`` into the run
directory: the learners (weights, eligibility queues, random streams), the start
samplers (buffers and numpy generator states), the cycle counter and every
metric row so far.  Cycles end with every lane between trials, so nothing else
is needed to continue exactly: a resumed run writes the same ``metrics.csv``
and weights, bit for bit, as one that was never interrupted.

The file is written to a temporary name, flushed and fsynced, then renamed
over the old one, so a run killed at any moment (``kill -9`` in the middle of a
write included) leaves the last complete checkpoint in place.  It holds only
arrays and strings and is read with ``allow_pickle=False``; a format version and
fingerprints of the configuration, the URDF and the scene are stored and
checked, so a checkpoint from another run is refused with a clear error.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import zipfile
from pathlib import Path

import numpy as np
import tomli_w

from armrl.config import to_table
from armrl.errors import ConfigError, TrainingError
from armrl.experiment import METRIC_COLUMNS, Trainer

FORMAT_VERSION = 1
NAME = "checkpoint.npz"


class CheckpointError(ConfigError):
    """A checkpoint that cannot be used: unreadable, from another run, or another format."""


def fingerprints(trainer: Trainer) -> dict[str, str]:
    """SHA-256 of the resolved configuration (but its number of cycles, which a resumed
    run may extend), the URDF file and the scene file."""
    config = tomli_w.dumps(to_table(dataclasses.replace(trainer.config, cycles=1))).encode()
    arm = Path(trainer.scene.arm.path).read_bytes()
    scene = Path(trainer.scene.path).read_bytes() if trainer.scene.path else b""
    return {
        name: hashlib.sha256(data).hexdigest()
        for name, data in (("config", config), ("urdf", arm), ("scene", scene))
    }


def _state(trainer: Trainer) -> dict[str, np.ndarray]:
    arrays = {f"agent/{k}": np.asarray(v) for k, v in trainer.agent.state().items()}
    arrays |= {f"sampler/{k}": v for k, v in trainer.sampler.state().items()}
    rngs = [g.bit_generator.state for g in trainer.sampler.rngs]
    arrays["sampler/rngs"] = np.array(json.dumps(rngs))
    arrays["cycle"] = np.array(trainer.cycle)
    arrays["total_steps"] = np.array(trainer.total_steps)
    for col in METRIC_COLUMNS:
        arrays[f"rows/{col}"] = np.array([row[col] for row in trainer.rows])
    arrays["format_version"] = np.array(FORMAT_VERSION)
    for name, digest in fingerprints(trainer).items():
        arrays[f"fingerprint/{name}"] = np.array(digest)
    return arrays


def write_checkpoint(run: Path, trainer: Trainer) -> Path:
    """Write ``run/checkpoint.npz`` atomically; return its path."""
    path = run / NAME
    tmp = run / (NAME + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, **_state(trainer))
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path


def _read(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no checkpoint to resume from") from None
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise CheckpointError(f"{path}: truncated or corrupted checkpoint ({exc})") from None


def restore_checkpoint(run: Path, trainer: Trainer) -> None:
    """Load ``run/checkpoint.npz`` into a freshly built ``trainer`` of the same run.

    Raises
    ------
    CheckpointError
        Naming the file and the mismatch: unreadable, another format version, another
        configuration, URDF or scene, or arrays of the wrong shape.
    """
    path = run / NAME
    arrays = _read(path)
    try:
        version = int(arrays["format_version"])
        if version != FORMAT_VERSION:
            raise CheckpointError(
                f"{path}: format version {version}, this armrl reads version {FORMAT_VERSION}"
            )
        for name, digest in fingerprints(trainer).items():
            if str(arrays[f"fingerprint/{name}"]) != digest:
                what = {
                    "config": "configuration (config.toml)",
                    "urdf": "URDF",
                    "scene": "scene file",
                }[name]
                raise CheckpointError(f"{path}: was written for another {what} than this run's")
        trainer.agent.load_state(
            {k.removeprefix("agent/"): v for k, v in arrays.items() if k.startswith("agent/")}
        )
        trainer.sampler.load_state({"buf": arrays["sampler/buf"], "pos": arrays["sampler/pos"]})
        for generator, state in zip(
            trainer.sampler.rngs, json.loads(str(arrays["sampler/rngs"])), strict=True
        ):
            generator.bit_generator.state = state
        trainer.cycle = int(arrays["cycle"])
        trainer.total_steps = int(arrays["total_steps"])
        columns = {col: arrays[f"rows/{col}"].tolist() for col in METRIC_COLUMNS}
    except CheckpointError:
        raise
    except (KeyError, ValueError, TypeError) as exc:
        raise CheckpointError(f"{path}: does not match this run ({exc})") from None
    trainer.rows = [
        {col: columns[col][k] for col in METRIC_COLUMNS} for k in range(len(columns["cycle"]))
    ]


def check_finite(trainer: Trainer, run: Path) -> None:
    """Stop with a clear error if any weight has become NaN or infinite.

    Raised before the cycle's checkpoint is written, so the last good one stays.
    """
    weights = trainer.agent.weights
    bad = ~np.isfinite(weights.reshape(weights.shape[0], -1)).all(axis=1)
    if bad.any():
        lanes = [int(s) for s in trainer.seeds[bad]]
        raise TrainingError(
            f"non-finite weights after cycle {trainer.cycle} (seeds {lanes}); training stopped. "
            f"The checkpoint after cycle {trainer.cycle - 1} in {run} is intact."
        )
