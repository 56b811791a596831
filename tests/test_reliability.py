"""Reliability: crash-safe checkpoints, exact resume, signals, bad files, numerical faults.

The kill test runs real ``armrl train`` subprocesses, kills them with SIGKILL at
random moments once they have written their ``config.toml`` (before the first
checkpoint, during a cycle, between cycles, in the middle of a checkpoint
write), resumes every one of them with ``--resume`` and
requires the same ``metrics.csv`` and weights, bit for bit, as a run that was
never interrupted.  In-process tests place SIGINT exactly: during cycle 1 (no
checkpoint yet) and after a cycle's last step (the cycle is kept).  Resuming
rewrites ``metrics.csv`` and ``agents.npz`` from the checkpoint; a checkpoint of
another configuration is refused naming the keys; ``--force`` only deletes a
directory of armrl's own run files; every run file is written atomically.
"""

from __future__ import annotations

import dataclasses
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

from armrl import ArmEnv, SceneError, URDFError
from armrl.cli import main
from armrl.config import read_toml
from armrl.model.scene import DEFAULT_SCENE, data_path, scene_from_table
from armrl.train.checkpoint import (
    FORMAT_VERSION,
    NAME,
    CheckpointError,
    atomic_open,
    restore_checkpoint,
    write_checkpoint,
)
from armrl.train.presets import preset
from armrl.train.runs import read_config, train_run, write_config, write_summary
from armrl.train.trainer import Trainer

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
    """Kills at random moments once the run exists (its config.toml is written, so that
    ``--resume`` applies); the first one at once, before the first checkpoint."""
    ref, wall = reference
    rng = np.random.default_rng(2)
    fractions = [0.0, *sorted(rng.uniform(0.1, 0.95, 3))]
    for k, fraction in enumerate(fractions):
        out = tmp_path / f"run{k}"
        started = time.perf_counter()
        proc = _train(out, *ARGS)
        while not (out / "config.toml").exists() and proc.poll() is None:
            time.sleep(0.005)
        time.sleep(fraction * max(wall - (time.perf_counter() - started), 0.0))
        proc.send_signal(signal.SIGKILL)
        proc.communicate()
        resumed = _train(out, "--resume", str(out))  # from cycle 0 if there is no checkpoint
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


def _files(run: Path) -> dict[str, bytes | None]:
    """Every entry of ``run`` and, for files, its contents."""
    return {p.name: p.read_bytes() if p.is_file() else None for p in sorted(run.iterdir())}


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
    err = capsys.readouterr().err
    assert "another configuration" in err and str(a_run / NAME) in err
    assert 'experiment: "q-tor" in the checkpoint, "ahc-tor" in this run' in err
    assert 'agent.kind: "q" in the checkpoint, "ahc" in this run' in err
    assert 'control: "torque" in the checkpoint, "torque"' not in err  # only what differs
    assert _files(a_run) == before


def test_a_changed_config_or_arm_or_format_is_refused(tmp_path, capsys, monkeypatch):
    run = _small_run(tmp_path)
    config = (run / "config.toml").read_text()
    changed = config.replace("beta = 0.5", "beta = 0.25").replace("gamma = 0.95", "")
    (run / "config.toml").write_text(changed)
    before = _files(run)
    assert main(["train", "--resume", str(run)]) == 2
    err = capsys.readouterr().err
    assert "another configuration" in err
    assert "agent.beta: 0.5 in the checkpoint, 0.25 in this run" in err
    assert "agent.gamma" not in err  # a dropped key takes its (equal) preset value
    assert _files(run) == before
    (run / "config.toml").write_text(config)

    trainer = Trainer(preset("q-tor", cycles=2, trials=30, seeds=2))
    with np.load(run / NAME) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["format_version"] = np.array(99)
    np.savez(run / NAME, **arrays)
    with pytest.raises(ValueError, match="format version 99"):
        restore_checkpoint(run, trainer)

    arrays["format_version"] = np.array(1)  # the layout before the config table was stored
    np.savez(run / NAME, **arrays)
    wanted = f"format version 1, this armrl reads version {FORMAT_VERSION}"
    with pytest.raises(CheckpointError, match=wanted):
        restore_checkpoint(run, trainer)

    arrays["format_version"] = np.array(FORMAT_VERSION)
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
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "non-finite weights after cycle 2" in err and "seeds [1]" in err
    assert "The checkpoint written before this cycle" in err
    with np.load(run / NAME) as data:
        assert int(data["cycle"]) == 1
        assert np.isfinite(data["agent/weights"]).all()


def test_write_checkpoint_leaves_no_partial_file(tmp_path):
    trainer = Trainer(preset("q-pos", cycles=1, trials=5, seeds=1))
    trainer.run_cycle()
    write_checkpoint(tmp_path, trainer, 1.5)
    assert sorted(p.name for p in tmp_path.iterdir()) == [NAME]
    fresh = Trainer(preset("q-pos", cycles=1, trials=5, seeds=1))
    assert restore_checkpoint(tmp_path, fresh) == 1.5  # the wall time up to the checkpoint
    assert fresh.rows == trainer.rows and fresh.cycle == 1


def _sigint(monkeypatch, cycle: int, during: bool) -> None:
    """Make ``armrl train`` (in this process) receive SIGINT in ``cycle``: at its first
    progress call (``during``) or just after its last step, once ``run_cycle`` returned."""
    original = Trainer.run_cycle

    def run_cycle(self, on_step=None, every=1):
        if during and self.cycle + 1 == cycle:

            def interrupted(trials, successes):
                signal.raise_signal(signal.SIGINT)
                return on_step(trials, successes)

            return original(self, interrupted, every)
        rows = original(self, on_step, every)
        if not during and self.cycle == cycle:
            signal.raise_signal(signal.SIGINT)
        return rows

    monkeypatch.setattr(Trainer, "run_cycle", run_cycle)


def _interrupted(tmp_path, capsys, monkeypatch, during: bool) -> tuple[Path, Path, str]:
    """An uninterrupted run, and the same run stopped by SIGINT during (or right after)
    its cycle 1; returns both directories and what the stopped one printed on stderr."""
    ref = _small_run(tmp_path, "ref")
    run = tmp_path / "run"
    argv = ["train", "q-tor", "--cycles", "2", "--trials", "30", "--seeds", "2"]
    with monkeypatch.context() as patch:
        _sigint(patch, cycle=1, during=during)
        assert main(argv + ["--out", str(run)]) == 130
    return ref, run, capsys.readouterr().err


def test_sigint_before_the_first_checkpoint_then_resume_is_exact(tmp_path, capsys, monkeypatch):
    ref, run, err = _interrupted(tmp_path, capsys, monkeypatch, during=True)
    assert "stopped by SIGINT during cycle 1; no cycle had ended" in err
    assert f"armrl train --resume {run}" in err
    assert sorted(p.name for p in run.iterdir()) == ["config.toml"]  # no checkpoint yet
    assert main(["train", "--resume", str(run)]) == 0
    assert "starting at cycle 0" in capsys.readouterr().out
    _same_run(ref, run)


def test_a_signal_after_a_cycles_last_step_keeps_the_cycle(tmp_path, capsys, monkeypatch):
    ref, run, err = _interrupted(tmp_path, capsys, monkeypatch, during=False)
    assert "stopped by SIGINT after cycle 1; the checkpoint after cycle 1 is kept" in err
    with np.load(run / NAME) as data:
        assert int(data["cycle"]) == 1  # the completed cycle was not thrown away
    assert main(["train", "--resume", str(run)]) == 0
    assert f"resuming {run} after cycle 1 of 2" in capsys.readouterr().out
    _same_run(ref, run)


@pytest.mark.parametrize("via", ["cli", "train_run"])
def test_resume_rewrites_stale_metrics_and_agents(tmp_path, capsys, via):
    """A kill after the last cycle's checkpoint but before metrics.csv and agents.npz were
    rewritten left them a cycle behind; resuming rewrites both from the checkpoint."""
    ref = _small_run(tmp_path, "ref")
    run = tmp_path / "run"
    shutil.copytree(ref, run)
    one = tmp_path / "one"  # the same run, after cycle 1
    train_run(one, dataclasses.replace(read_config(run), cycles=1))
    shutil.copy(one / "agents.npz", run / "agents.npz")  # an older agents.npz
    lines = (run / "metrics.csv").read_text().splitlines(keepends=True)
    (run / "metrics.csv").write_text("".join(lines[:-1]))  # its last row lost
    (run / "summary.json").unlink()
    if via == "cli":
        assert main(["train", "--resume", str(run)]) == 0
    else:
        train_run(run, read_config(run))
    _same_run(ref, run)
    assert (run / "summary.json").is_file()


def test_a_lost_checkpoint_or_too_few_cycles_are_refused(tmp_path, capsys):
    run = _small_run(tmp_path)
    capsys.readouterr()
    assert main(["train", "--resume", str(run), "--cycles", "1"]) == 2
    err = capsys.readouterr().err
    assert "cycles: 1 is fewer than the 2 cycles" in err and str(run / NAME) in err
    (run / NAME).unlink()
    before = _files(run)
    assert main(["train", "--resume", str(run)]) == 2
    err = capsys.readouterr().err
    assert f"{run / NAME}: missing beside metrics.csv and agents.npz" in err
    assert _files(run) == before  # not started over


@pytest.mark.parametrize(
    "extra, named",
    [
        (["--seeds", "3"], "--seeds"),
        (["--set", "agent.beta=0.1", "--trials", "5"], "--trials, --set"),
        (["--seed", "0"], "--seed"),
        (["--table1"], "--table1"),
        (["q-tor"], "EXPERIMENT"),
        (["--out", "elsewhere", "--force"], "--out, --force"),
    ],
)
def test_resume_rejects_the_options_it_would_ignore(tmp_path, capsys, extra, named):
    run = tmp_path / "run"
    run.mkdir()
    write_config(run, preset("q-tor", cycles=1, trials=5))
    before = _files(run)
    assert main(["train", "--resume", str(run), *extra]) == 2
    err = capsys.readouterr().err
    assert f"{named} cannot be given with it (only --cycles" in err
    assert _files(run) == before


def test_resume_on_another_number_of_threads_continues_the_same_run(tmp_path, capsys):
    """--threads may change on --resume: the split of the lanes changes no result, so a
    run of one thread resumed on three ends as the run of three threads throughout."""
    base = ["q-tor", "--trials", "30", "--seeds", "8", "--seed", "3"]
    whole = tmp_path / "whole"
    assert main(["train", *base, "--cycles", "2", "--threads", "3", "--out", str(whole)]) == 0
    part = tmp_path / "part"
    assert main(["train", *base, "--cycles", "1", "--threads", "1", "--out", str(part)]) == 0
    assert main(["train", "--resume", str(part), "--cycles", "2", "--threads", "3"]) == 0
    assert "resuming" in capsys.readouterr().out
    _same_run(whole, part)
    assert read_config(part).threads == 3


def test_force_only_deletes_an_armrl_run_directory(tmp_path, capsys):
    run = _small_run(tmp_path)
    (run / "notes.txt").write_text("mine")
    (run / "plots").mkdir()
    (run / f"{NAME}.tmp").write_bytes(b"left by a kill -9")
    before = _files(run)
    argv = ["train", "q-tor", "--cycles", "1", "--trials", "10", "--out", str(run), "--force"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "does not look like an armrl run directory" in err and "notes.txt, plots" in err
    assert "checkpoint.npz.tmp" not in err  # armrl's own temporary file is expected
    assert _files(run) == before
    (run / "notes.txt").unlink()
    (run / "plots").rmdir()
    mine = tmp_path / "mine.csv"  # a link named as a run file is not one of armrl's files
    mine.write_text("mine")
    (run / "metrics.csv").rename(tmp_path / "metrics.csv")
    (run / "metrics.csv").symlink_to(mine)
    assert main(argv) == 2 and "holds metrics.csv." in capsys.readouterr().err
    assert mine.read_text() == "mine" and (run / "metrics.csv").is_symlink()
    (run / "metrics.csv").unlink()
    (tmp_path / "metrics.csv").rename(run / "metrics.csv")
    assert main(argv) == 0
    assert sorted(p.name for p in run.iterdir()) == sorted(
        ["config.toml", "metrics.csv", "summary.json", "agents.npz", NAME]
    )
    # an --out that is a file, and a directory with only part of a run, are not written into
    (tmp_path / "file").write_text("x")
    assert main(["train", "q-tor", "--out", str(tmp_path / "file")]) == 2
    assert "is not a directory" in capsys.readouterr().err
    partial = tmp_path / "partial"
    partial.mkdir()
    (partial / "metrics.csv").write_text("rows")
    assert main(["train", "q-tor", "--out", str(partial)]) == 2
    assert "already holds a run" in capsys.readouterr().err


def test_run_files_are_written_atomically(tmp_path, monkeypatch):
    trainer = Trainer(preset("q-pos", cycles=1, trials=5, seeds=1))
    trainer.run_cycle()
    write_config(tmp_path, trainer.config)
    write_summary(tmp_path, trainer, 2.0)
    before = _files(tmp_path)

    def fail(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", fail)
    other = preset("q-pos", cycles=7, trials=5, seeds=1)
    with pytest.raises(OSError, match="disk full"):
        write_config(tmp_path, other)
    with pytest.raises(OSError, match="disk full"):
        write_summary(tmp_path, trainer, 3.0)
    assert _files(tmp_path) == before  # the old files whole, no temporary file left
    monkeypatch.undo()
    with pytest.raises(ZeroDivisionError), atomic_open(tmp_path / "config.toml", "w") as fh:
        fh.write("half")
        raise ZeroDivisionError  # the writer fails half-way
    assert _files(tmp_path) == before


def test_summary_rate_of_a_resumed_run_covers_the_whole_run(tmp_path):
    """steps_per_second = total steps / training wall time summed over the sessions (the
    checkpoint carries the time so far), not the last session's time alone."""
    run = tmp_path / "run"
    config = preset("q-tor", cycles=2, trials=20, seeds=1)
    train_run(run, dataclasses.replace(config, cycles=1))
    with np.load(run / NAME) as data:
        arrays = {k: data[k] for k in data.files}
    assert 0 < float(arrays["wall_seconds"]) < 60
    arrays["wall_seconds"] = np.array(1000.0)  # as if the first session had lasted 1000 s
    np.savez(run / NAME, **arrays)
    started = time.perf_counter()
    summary = train_run(run, config)
    session = time.perf_counter() - started
    with np.load(run / NAME) as data:
        total = float(data["wall_seconds"])  # up to cycle 2's checkpoint
    assert 1000 < total <= summary["wall_seconds"] <= 1000 + session + 1e-3
    rate = summary["total_steps"] / summary["wall_seconds"]
    assert summary["steps_per_second"] == pytest.approx(rate, abs=0.1)
    # resuming a finished run trains nothing and keeps the whole run's figures
    again = train_run(run, config)
    assert again["wall_seconds"] == pytest.approx(total, abs=0.5)
    assert again["total_steps"] == summary["total_steps"]


def test_a_scene_without_valid_starts_is_a_clear_error(tmp_path, capsys):
    """Twelve overlapping circles around the base: link 1 touches one at any angle."""
    lines = [f'urdf = "{data_path("urdf", "two_link.urdf")}"']
    for a in np.linspace(0.0, 2 * np.pi, 12, endpoint=False):
        center = [round(0.25 * float(np.cos(a)), 6), round(0.25 * float(np.sin(a)), 6)]
        lines += ["[[obstacles]]", 'kind = "circle"', f"center = {center}", "radius = 0.1"]
    scene = tmp_path / "full.toml"
    scene.write_text("\n".join(lines) + "\n")
    out = tmp_path / "run"
    assert main(["train", "q-tor", "--scene", str(scene), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"armrl train: error: {scene.resolve()}: " in err
    assert "obstacles fill the workspace" in err
    assert not out.exists()
    env = ArmEnv(scene=scene)  # the environment says the same, not a RuntimeError
    with pytest.raises(SceneError, match="obstacles fill the workspace"):
        env.reset(seed=0)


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
