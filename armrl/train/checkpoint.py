"""Crash-safe checkpoints of a training run, and exact resume.

After every cycle ``armrl train`` writes ``checkpoint.npz`` into the run
directory: the learners (weights, eligibility queues, random streams), the start
samplers (buffers and numpy generator states), the cycle counter and every
metric row so far.  Cycles end with every lane between trials, so nothing else
is needed to continue exactly: a resumed run writes the same ``metrics.csv``
and weights, bit for bit, as one that was never interrupted.

The file is written to a temporary name, flushed and fsynced, then renamed
over the old one (:func:`atomic_open`, which every file of a run directory is
written with), so a run killed at any moment (``kill -9`` in the middle of a
write included) leaves the last complete checkpoint in place.  It holds only
arrays and strings and is read with ``allow_pickle=False``; a format version,
the resolved configuration table and fingerprints of the URDF and the scene file
are stored and checked, so a checkpoint from another run is refused with a clear
error that names what differs.  It also holds the training wall time up to it,
so that a resumed run's ``summary.json`` reports the whole run's speed.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from armrl.config import to_table
from armrl.errors import ConfigError, TrainingError
from armrl.train.presets import without_other_learner
from armrl.train.trainer import METRIC_COLUMNS, Trainer

FORMAT_VERSION = 2  # 2: the configuration table and the wall time are stored
NAME = "checkpoint.npz"


class CheckpointError(ConfigError):
    """A checkpoint that cannot be used: unreadable, from another run, or another format."""


@contextlib.contextmanager
def atomic_open(path: Path, mode: str = "wb", **kwargs: Any) -> Iterator[IO]:
    """Write ``path`` atomically: a file object on ``path.tmp`` which, when the block ends
    without an exception, is flushed, fsynced and renamed over ``path`` (and the folder
    fsynced, so the rename survives a power cut).

    A reader, or a process killed at any moment, sees the old file or the new one, never
    a part.  If the block raises, the temporary file is removed and ``path`` is untouched.

    Parameters
    ----------
    path
        The file to write.
    mode, kwargs
        As for :func:`open`: ``"wb"``, or ``"w"`` (with e.g. ``newline=""``) for text.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if os.name == "posix":  # folders cannot be opened (nor need fsync) on Windows
        folder = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(folder)
        finally:
            os.close(folder)


def fingerprints(trainer: Trainer) -> dict[str, str]:
    """SHA-256 of the URDF file and of the scene file."""
    arm = Path(trainer.scene.arm.path).read_bytes()
    scene = Path(trainer.scene.path).read_bytes() if trainer.scene.path else b""
    return {
        name: hashlib.sha256(data).hexdigest() for name, data in (("urdf", arm), ("scene", scene))
    }


def _state(trainer: Trainer, wall_seconds: float) -> dict[str, np.ndarray]:
    arrays = {f"agent/{k}": np.asarray(v) for k, v in trainer.agent.state().items()}
    arrays |= {f"sampler/{k}": v for k, v in trainer.sampler.state().items()}
    rngs = [g.bit_generator.state for g in trainer.sampler.rngs]
    arrays["sampler/rngs"] = np.array(json.dumps(rngs))
    arrays["cycle"] = np.array(trainer.cycle)
    arrays["total_steps"] = np.array(trainer.total_steps)
    arrays["wall_seconds"] = np.array(float(wall_seconds))
    for col in METRIC_COLUMNS:
        arrays[f"rows/{col}"] = np.array([row[col] for row in trainer.rows])
    arrays["format_version"] = np.array(FORMAT_VERSION)
    arrays["config"] = np.array(json.dumps(to_table(trainer.config)))
    for name, digest in fingerprints(trainer).items():
        arrays[f"fingerprint/{name}"] = np.array(digest)
    return arrays


def write_checkpoint(run: Path, trainer: Trainer, wall_seconds: float) -> Path:
    """Write ``run/checkpoint.npz`` atomically; return its path.

    Parameters
    ----------
    run
        The run directory.
    trainer
        The run, between two cycles.
    wall_seconds
        Training wall time of the run so far, summed over its sessions.
    """
    path = run / NAME
    with atomic_open(path) as fh:
        np.savez(fh, **_state(trainer, wall_seconds))
    return path


def _flat(table: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in table.items():
        if isinstance(value, dict):
            out |= _flat(value, f"{prefix}{key}.")
        else:
            out[f"{prefix}{key}"] = value
    return out


def _show(table: dict[str, Any], key: str) -> str:
    return json.dumps(table[key]) if key in table else "unset"


def config_differences(saved: dict[str, Any], current: dict[str, Any]) -> list[str]:
    """The keys in which two configuration tables differ, each as ``key: A in the checkpoint,
    B in this run`` (``unset`` for a missing key); ``cycles`` and ``steps`` are not
    compared, since a resumed run may train on past its planned budget, nor ``threads``,
    which changes no result (:mod:`armrl.sim.threads`)."""
    a, b = _flat(saved), _flat(current)
    unset = object()
    return [
        f"{key}: {_show(a, key)} in the checkpoint, {_show(b, key)} in this run"
        for key in sorted((a.keys() | b.keys()) - {"cycles", "steps", "threads"})
        if a.get(key, unset) != b.get(key, unset)
    ]


def _read(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no checkpoint to resume from") from None
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise CheckpointError(
            f"{path}: truncated or corrupted checkpoint ({type(exc).__name__}), so the run "
            "cannot be resumed from it; start it again with --force, or train another --out"
        ) from None


def restore_checkpoint(run: Path, trainer: Trainer) -> float:
    """Load ``run/checkpoint.npz`` into a freshly built ``trainer`` of the same run.

    Returns
    -------
    float
        The run's training wall time up to the checkpoint (seconds, all sessions).

    Raises
    ------
    CheckpointError
        Naming the file and the mismatch: unreadable, another format version, another
        configuration (naming the differing keys and both values), URDF or scene, or
        arrays of the wrong shape.
    """
    path = run / NAME
    arrays = _read(path)
    try:
        version = int(arrays["format_version"])
        if version != FORMAT_VERSION:
            raise CheckpointError(
                f"{path}: format version {version}, this armrl reads version {FORMAT_VERSION}"
            )
        saved = without_other_learner(json.loads(str(arrays["config"])))
        saved.setdefault("package_dirs", [])  # written before the key existed: none given
        diffs = config_differences(saved, to_table(trainer.config))
        if diffs:
            raise CheckpointError(
                f"{path}: was written for another configuration than this run's: "
                + "; ".join(diffs)
            )
        for name, digest in fingerprints(trainer).items():
            if str(arrays[f"fingerprint/{name}"]) != digest:
                what = {"urdf": "URDF", "scene": "scene file"}[name]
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
        wall_seconds = float(arrays["wall_seconds"])
        columns = {col: arrays[f"rows/{col}"].tolist() for col in METRIC_COLUMNS}
    except CheckpointError:
        raise
    except (KeyError, ValueError, TypeError, AttributeError) as exc:
        raise CheckpointError(f"{path}: does not match this run ({exc})") from None
    trainer.rows = [
        {col: columns[col][k] for col in METRIC_COLUMNS} for k in range(len(columns["cycle"]))
    ]
    return wall_seconds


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
            f"The checkpoint written before this cycle in {run} is intact."
        )
