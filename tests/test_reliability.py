"""Reliability: crash-safe checkpoints, exact resume, signals, bad files, numerical faults.

The kill test runs real ``armrl train`` subprocesses, kills them with SIGKILL at
random moments (during a cycle, between cycles, in the middle of a checkpoint
write), resumes them and requires the same ``metrics.csv`` and weights, bit for
bit, as a run that was never interrupted.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from armrl import SceneError, URDFError
from armrl.checkpoint import NAME, restore_checkpoint, write_checkpoint
from armrl.cli import main
from armrl.config import read_toml
from armrl.experiment import Trainer, preset
from armrl.scene import DEFAULT_SCENE, data_path, scene_from_table

ARGS = ["q-tor", "--cycles", "6", "--trials", "400", "--seeds", "2", "--seed", "11"]


def _train(out: Path, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "armrl.cli", "train", *extra]
    return subprocess.Popen(
        cmd + (["--out", str(out)] if "--resume" not in extra else []),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _same_run(a: Path, b: Path) -> None:
    assert (a / "metrics.csv").read_text() == (b / "metrics.csv").read_text()
    with np.load(a / "agents.npz") as x, np.load(b / "agents.npz") as y:
        assert sorted(x.files) == sorted(y.files)
        for key in x.files:
            np.testing.assert_array_equal(x[key], y[key], err_msg=key)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> tuple[Path, float]:
    """An uninterrupted run and its wall time."""
    out = tmp_path_factory.mktemp("ref") / "run"
    started = time.perf_counter()
    proc = _train(out, *ARGS)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    return out, time.perf_counter() - started


@pytest.mark.slow
def test_kill_minus_nine_at_random_moments_then_resume_is_exact(reference, tmp_path):
    ref, wall = reference
    rng = np.random.default_rng(2)
    moments = sorted(rng.uniform(0.2, 0.95, 4) * wall)
    for k, moment in enumerate(moments):
        out = tmp_path / f"run{k}"
        proc = _train(out, *ARGS)
        time.sleep(moment)
        proc.send_signal(signal.SIGKILL)
        proc.communicate()
        if (out / NAME).exists():
            resumed = _train(out, "--resume", str(out))
        else:  # killed before the first checkpoint: nothing to resume, start again
            resumed = _train(out, *ARGS, "--force")
        _, err = resumed.communicate(timeout=300)
        assert resumed.returncode == 0, err
        _same_run(ref, out)


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signals_keep_the_last_checkpoint_and_say_how_to_resume(reference, tmp_path, sig, code):
    ref, _ = reference
    out = tmp_path / "run"
    proc = _train(out, *ARGS)
    deadline = time.time() + 120
    while not (out / NAME).exists() and time.time() < deadline:
        time.sleep(0.02)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    if proc.returncode == 0:  # the run finished before the signal landed
        _same_run(ref, out)
        return
    assert proc.returncode == code, err
    assert f"armrl train --resume {out}" in err
    resumed = _train(out, "--resume", str(out))
    _, err = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, err
    _same_run(ref, out)


def _small_run(tmp_path: Path, name: str = "run", experiment: str = "q-tor") -> Path:
    out = tmp_path / name
    argv = ["train", experiment, "--cycles", "2", "--trials", "30", "--seeds", "2"]
    assert main(argv + ["--out", str(out)]) == 0
    return out


def _files(run: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(run.iterdir())}


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty"])
def test_a_damaged_checkpoint_is_refused_and_nothing_is_overwritten(tmp_path, capsys, damage):
    run = _small_run(tmp_path)
    path = run / NAME
    data = path.read_bytes()
    path.write_bytes(
        {"truncate": data[: len(data) // 2], "garbage": b"\x00junk" * 100, "empty": b""}[damage]
    )
    before = _files(run)
    assert main(["train", "--resume", str(run), "--cycles", "3"]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "truncated or corrupted" in err
    assert _files(run) == before


def test_a_checkpoint_of_another_run_is_refused(tmp_path, capsys):
    q_run = _small_run(tmp_path, "q")
    a_run = _small_run(tmp_path, "a", "ahc-tor")
    shutil.copy(q_run / NAME, a_run / NAME)
    before = _files(a_run)
    assert main(["train", "--resume", str(a_run), "--cycles", "3"]) == 2
    assert "another configuration" in capsys.readouterr().err
    assert _files(a_run) == before


def test_a_changed_config_or_arm_or_format_is_refused(tmp_path, capsys, monkeypatch):
    run = _small_run(tmp_path)
    config = (run / "config.toml").read_text()
    (run / "config.toml").write_text(config.replace("beta = 0.5", "beta = 0.25"))
    assert main(["train", "--resume", str(run)]) == 2
    assert "another configuration" in capsys.readouterr().err
    (run / "config.toml").write_text(config)

    trainer = Trainer(preset("q-tor", cycles=2, trials=30, seeds=2))
    with np.load(run / NAME) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["format_version"] = np.array(99)
    np.savez(run / NAME, **arrays)
    with pytest.raises(ValueError, match="format version 99"):
        restore_checkpoint(run, trainer)

    arrays["format_version"] = np.array(1)
    arrays["fingerprint/urdf"] = np.array("0" * 64)
    np.savez(run / NAME, **arrays)
    with pytest.raises(ValueError, match="another URDF"):
        restore_checkpoint(run, trainer)


def test_an_existing_run_is_not_overwritten_without_force(tmp_path, capsys):
    run = _small_run(tmp_path)
    before = _files(run)
    argv = ["train", "q-tor", "--cycles", "1", "--trials", "10", "--out", str(run)]
    assert main(argv) == 2
    assert "--resume" in capsys.readouterr().err and _files(run) == before
    assert main(argv + ["--force"]) == 0


def test_non_finite_weights_stop_training_and_keep_the_last_good_checkpoint(
    tmp_path, capsys, monkeypatch
):
    original = Trainer.run_cycle

    def poisoned(self, *args, **kwargs):
        rows = original(self, *args, **kwargs)
        if self.cycle == 2:
            self.agent.weights[1, 0, 0] = np.nan
        return rows

    monkeypatch.setattr(Trainer, "run_cycle", poisoned)
    run = tmp_path / "run"
    argv = [
        "train",
        "ahc-pos",
        "--cycles",
        "3",
        "--trials",
        "20",
        "--seeds",
        "2",
        "--out",
        str(run),
    ]
    assert main(argv) == 3
    err = capsys.readouterr().err
    assert "non-finite weights after cycle 2" in err and "seeds [1]" in err
    with np.load(run / NAME) as data:
        assert int(data["cycle"]) == 1
        assert np.isfinite(data["agent/weights"]).all()


def test_write_checkpoint_leaves_no_partial_file(tmp_path):
    trainer = Trainer(preset("q-pos", cycles=1, trials=5, seeds=1))
    trainer.run_cycle()
    write_checkpoint(tmp_path, trainer)
    assert sorted(p.name for p in tmp_path.iterdir()) == [NAME]
    fresh = Trainer(preset("q-pos", cycles=1, trials=5, seeds=1))
    restore_checkpoint(tmp_path, fresh)
    assert fresh.rows == trainer.rows and fresh.cycle == 1


# -- bad scene files: structured mutations get SceneError/URDFError or load ---------------------
_BASE = read_toml(DEFAULT_SCENE)
_VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**12), 10**12),
    st.text(max_size=5),
    st.booleans(),
    st.lists(st.floats(), max_size=4),
    st.just({}),
    st.none(),
)


def _paths(table, prefix=()):
    for key, value in table.items():
        yield prefix + (key,)
        if isinstance(value, dict):
            yield from _paths(value, prefix + (key,))
        elif isinstance(value, list) and value and isinstance(value[0], dict):
            for k, item in enumerate(value):
                yield from _paths(item, prefix + (key, k))


_ALL = list(_paths(_BASE))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(
        st.tuples(st.sampled_from(_ALL), st.sampled_from(["drop", "set", "dup"]), _VALUES),
        min_size=1,
        max_size=3,
    )
)
def test_mutated_scene_tables_fail_cleanly(edits):
    import copy

    table = copy.deepcopy(_BASE)
    for path, action, value in edits:
        node = table
        try:
            for part in path[:-1]:
                node = node[part]
            last = path[-1]
            if action == "drop":
                del node[last]
            elif action == "set":
                node[last] = value
            elif isinstance(node, dict):
                node[f"{last}_copy"] = node[last]  # an unknown key
        except (KeyError, IndexError, TypeError):
            continue
    table["urdf"] = (
        str(data_path("urdf", "two_link.urdf"))
        if isinstance(table.get("urdf"), str) and table["urdf"].endswith("two_link.urdf")
        else table.get("urdf")
    )
    if table["urdf"] is None:
        del table["urdf"]
    try:
        scene_from_table(table, base=Path(DEFAULT_SCENE).parent)
    except (SceneError, URDFError) as exc:
        assert str(exc)


def test_scene_key_errors_name_the_key(tmp_path):
    table = read_toml(DEFAULT_SCENE)
    table["sim"]["substeps"] = 0
    with pytest.raises(SceneError, match=r"sim\.substeps"):
        scene_from_table(table, base=Path(DEFAULT_SCENE).parent)
    table = read_toml(DEFAULT_SCENE)
    table["obstacles"][1]["radius"] = float("nan")
    with pytest.raises(SceneError, match=r"obstacles\[1\]\.radius|obstacles.radius"):
        scene_from_table(table, base=Path(DEFAULT_SCENE).parent)


def test_the_cli_module_runs_as_a_program():
    """The subprocess tests above run ``python -m armrl.cli``."""
    out = subprocess.run(
        [sys.executable, "-m", "armrl.cli", "--help"],
        capture_output=True,
        text=True,
        env=os.environ,
        timeout=60,
    )
    assert out.returncode == 0 and "train" in out.stdout
