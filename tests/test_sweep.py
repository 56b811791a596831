"""Tests of ``armrl sweep`` (:mod:`armrl.tools.sweep`).

* A real local Ray instance (2 CPUs) runs a tiny sweep; its ``sweep.csv`` and every
  point's ``metrics.csv`` and ``agents.npz`` are byte for byte those of the ``local``
  backend (process pool), and its checkpoints hold the same arrays (but the wall time);
  a point cut back to an unfinished checkpoint resumes on Ray to the same numbers.
* Resume after an interrupted sweep reruns nothing that had finished (files untouched,
  by their modification times), resumes an unfinished point from its checkpoint and
  reruns a deleted one, to exactly the numbers of the uninterrupted sweep.
* A real ``armrl sweep`` subprocess killed with SIGKILL while points run (some
  finished, some between checkpoints) takes its worker processes with it, and
  ``--resume`` reruns none of the finished points, resumes the others from their
  checkpoints and ends with the ``sweep.csv``, ``metrics.csv`` and ``agents.npz`` of an
  uninterrupted sweep.
* ``config`` may name a config file (a run's ``config.toml`` or a hand-written file of
  overrides) relative to the sweep file; a sweep of a run's file with no grid
  reproduces the run.
* A point that fails at run time (a scene file that does not exist) is recorded in
  ``sweep.csv``, ``summary.md`` and its ``error.txt``; the other points finish and the
  command exits 1.
* Bad sweep files and config files get errors naming the key; ``--backend ray``
  without Ray says how to install it and ``--address`` without ``--backend ray`` is an
  error, both exiting 2 before anything is written.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from armrl.cli import main
from armrl.errors import ConfigError
from armrl.model.data import data_path
from armrl.tools.sweep import load_sweep, parse_sweep, run_sweep, seed_results
from armrl.train.presets import config_from_table
from armrl.train.runs import train_run, write_config

TINY = """
experiment = "ahc-pos"
metric = "final_successes"
seeds = 2

[config]
trials = 20
cycles = 2

[grid]
experiment = ["ahc-pos", "ahc-tor"]
"agent.alpha" = [0.05, 0.1]
"""


def _write(tmp_path: Path, text: str, name: str = "sweep.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _files(run: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in sorted(run.iterdir())}


def _same_point(a: Path, b: Path) -> None:
    """Run directories ``a`` and ``b`` hold the same numbers: ``metrics.csv`` and
    ``agents.npz`` byte for byte, and every array of the checkpoint but its wall time."""
    for name in ("metrics.csv", "agents.npz"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), (a, name)
    with np.load(a / "checkpoint.npz") as x, np.load(b / "checkpoint.npz") as y:
        keys = sorted(set(x.files) - {"wall_seconds"})
        assert keys == sorted(set(y.files) - {"wall_seconds"})
        for key in keys:
            np.testing.assert_array_equal(x[key], y[key], err_msg=f"{a} {key}")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """The tiny sweep, run once with the local backend on 2 processes."""
    root = tmp_path_factory.mktemp("sweep")
    sweep = load_sweep(_write(root, TINY))
    states = run_sweep(sweep, root / "local", workers=2, log=lambda line: None)
    assert all(s.status == "done" for s in states.values())
    return sweep, root / "local"


def _cut_back(sweep, out: Path, pid: str, tmp: Path) -> None:
    """Make point ``pid`` look killed after its first cycle."""
    point = next(p for p in sweep.points if p.id == pid)
    partial = tmp / f"partial-{pid}"
    train_run(partial, dataclasses.replace(point.config, cycles=1))
    for name in ("checkpoint.npz", "metrics.csv", "agents.npz"):
        shutil.copy(partial / name, out / pid / name)
    (out / pid / "summary.json").unlink()


def test_outputs(tiny):
    sweep, out = tiny
    assert [p.id for p in sweep.points] == ["p000", "p001", "p002", "p003"]
    for point in sweep.points:
        run = out / point.id
        for name in ("config.toml", "metrics.csv", "summary.json", "agents.npz", "checkpoint.npz"):
            assert (run / name).is_file(), (point.id, name)
    with open(out / "sweep.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 * 2
    assert list(rows[0]) == [
        "point",
        "experiment",
        "agent.alpha",
        "seed",
        "status",
        "final_successes",
        "final_steps",
        "error",
    ]
    assert [(r["point"], r["experiment"], r["agent.alpha"], r["seed"]) for r in rows[:2]] == [
        ("p000", "ahc-pos", "0.05", "0"),
        ("p000", "ahc-pos", "0.05", "1"),
    ]
    assert {r["status"] for r in rows} == {"done"}
    summary = (out / "summary.md").read_text()
    assert "| rank | point | experiment | agent.alpha | final_successes | final_steps |" in summary
    assert summary.count("| p00") == 4
    assert (out / "sweep.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.slow
def test_ray_matches_local_and_resumes(tiny, tmp_path):
    ray = pytest.importorskip("ray")
    sweep, local = tiny
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level="WARNING")
    try:
        out = tmp_path / "ray"
        states = run_sweep(sweep, out, backend="ray", log=lambda line: None)
        assert all(s.status == "done" for s in states.values())
        assert (out / "sweep.csv").read_text() == (local / "sweep.csv").read_text()
        for point in sweep.points:
            _same_point(out / point.id, local / point.id)
        _cut_back(sweep, out, "p002", tmp_path)
        lines = []
        run_sweep(sweep, out, backend="ray", resume=True, log=lines.append)
        assert any("p002" in line and "resuming after cycle 1" in line for line in lines)
        _same_point(out / "p002", local / "p002")
    finally:
        ray.shutdown()


def test_resume_reruns_nothing_finished(tiny, tmp_path):
    sweep, local = tiny
    out = tmp_path / "resumed"
    shutil.copytree(local, out)  # copy2: modification times kept
    _cut_back(sweep, out, "p001", tmp_path)
    shutil.rmtree(out / "p003")
    before = {pid: _files(out / pid) for pid in ("p000", "p002")}
    with pytest.raises(ConfigError, match="already holds a sweep; use --resume"):
        run_sweep(sweep, out, log=lambda line: None)
    lines = []
    states = run_sweep(sweep, out, resume=True, workers=1, log=lines.append)
    assert all(s.status == "done" for s in states.values())
    assert states["p000"].skipped and states["p002"].skipped
    assert not states["p001"].skipped and not states["p003"].skipped
    assert any("p001" in line and "resuming after cycle 1" in line for line in lines)
    for pid, mtimes in before.items():
        assert _files(out / pid) == mtimes, pid
    for pid in ("p001", "p003"):
        _same_point(out / pid, local / pid)
        assert (out / pid / "summary.json").is_file()
    assert (out / "sweep.csv").read_text() == (local / "sweep.csv").read_text()

    other = load_sweep(_write(tmp_path, TINY.replace("trials = 20", "trials = 21"), "b.toml"))
    with pytest.raises(ConfigError, match="points differ"):
        run_sweep(other, out, resume=True, log=lambda line: None)


KILLED = """
seeds = 2

[config]
trials = 2000

[grid]
cycles = [1, 4]
"agent.alpha" = [0.05, 0.1]
"""


def _children(pid: int) -> set[int]:
    """The live (not zombie) child processes of ``pid``, from ``/proc``."""
    out = set()
    for entry in Path("/proc").iterdir():
        try:
            state, ppid = (entry / "stat").read_text().rpartition(")")[2].split()[:2]
        except (OSError, ValueError):  # not a process, or one that just ended
            continue
        if int(ppid) == pid and state != "Z":
            out.add(int(entry.name))
    return out


def _alive(pid: int) -> bool:
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rpartition(")")[2].split()[0] != "Z"
    except OSError:
        return False


def _sweep_cli(path: Path, out: Path, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "armrl.cli", "sweep", str(path), "--out", str(out)]
    return subprocess.Popen(
        [*cmd, "--workers", "2", *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_killed_sweep_resumes_to_the_uninterrupted_numbers(tmp_path):
    path = _write(tmp_path, KILLED)
    out = tmp_path / "killed"
    points = ("p000", "p001", "p002", "p003")  # 1, 1, 4 and 4 cycles

    def finished() -> set[str]:
        return {pid for pid in points if (out / pid / "summary.json").exists()}

    proc = _sweep_cli(path, out)
    deadline = time.monotonic() + 120
    while True:  # until a point has finished and a 4-cycle one has a checkpoint
        done = finished()
        if done and any((out / p / "checkpoint.npz").exists() for p in {"p002", "p003"} - done):
            break
        assert proc.poll() is None, (
            "the sweep ended before it could be killed:\n" + (proc.communicate()[0])
        )
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail("no point finished, or none checkpointed, in 120 s")
        time.sleep(0.005)
    workers = _children(proc.pid)
    os.kill(proc.pid, signal.SIGKILL)  # the driver only, as kill -9 PID
    proc.wait()  # not communicate(): a surviving worker would hold stdout open
    written = {pid: _files(out / pid) for pid in points if (out / pid).is_dir()}
    deadline = time.monotonic() + 10
    try:
        while any(_alive(w) for w in workers):
            assert time.monotonic() < deadline, "the workers outlived the killed driver"
            time.sleep(0.01)
    finally:  # a failure leaves no orphans behind
        for worker in filter(_alive, workers):
            os.kill(worker, signal.SIGKILL)
    proc.communicate()
    assert {pid: _files(out / pid) for pid in written} == written  # nothing written since
    done = finished()
    running = {pid for pid in written if "checkpoint.npz" in written[pid]} - done
    assert done and running

    resumed = _sweep_cli(path, out, "--resume")
    log = resumed.communicate(timeout=120)[0].splitlines()
    assert resumed.returncode == 0, log
    for pid in done:
        assert _files(out / pid) == written[pid], pid
        assert any(pid in line and "already finished" in line for line in log), pid
    for pid in running:
        assert any(pid in line and "resuming after cycle" in line for line in log), pid

    ref = tmp_path / "uninterrupted"
    states = run_sweep(load_sweep(path), ref, workers=1, log=lambda line: None)
    assert all(s.status == "done" for s in states.values())
    assert (out / "sweep.csv").read_text() == (ref / "sweep.csv").read_text()
    for pid in points:
        _same_point(out / pid, ref / pid)


def test_config_file_of_a_run(tmp_path):
    """A sweep of a run's ``config.toml`` (relative path) with no grid reproduces the run."""
    config = config_from_table(
        {"trials": 20, "cycles": 2, "seeds": 2, "seed": 3, "agent": {"beta": 0.001}}, "q-pos"
    )
    run = tmp_path / "runs" / "base"
    run.mkdir(parents=True)
    write_config(run, config)  # as armrl train writes it
    train_run(run, config)
    path = _write(tmp_path / "runs", 'config = "base/config.toml"\n', "again.toml")
    sweep = load_sweep(path)
    assert sweep.seeds == (3, 4)  # the run's lanes
    assert [(p.params, p.config) for p in sweep.points] == [({}, config)]
    run_sweep(sweep, tmp_path / "out", workers=1, log=lambda line: None)
    assert (tmp_path / "out" / "p000" / "config.toml").read_text() == (
        run / "config.toml"
    ).read_text()
    _same_point(tmp_path / "out" / "p000", run)

    text = 'config = "base/config.toml"\nseeds = 3\n[grid]\n"agent.beta" = [0.002, 0.004]\n'
    sweep = load_sweep(_write(tmp_path / "runs", text, "around.toml"))
    assert sweep.seeds == (3, 4, 5)
    for point, beta in zip(sweep.points, (0.002, 0.004), strict=True):
        agent = dataclasses.replace(config.agent, beta=beta)
        assert point.config == dataclasses.replace(config, seeds=3, agent=agent)


def test_config_file_of_overrides(tmp_path):
    """A hand-written file for ``armrl train --config``: its paths are its own."""
    (tmp_path / "base").mkdir()
    paper = data_path("scenes", "paper.toml")  # a scene must exist: its arm picks the preset
    urdf = str(data_path("urdf", "two_link.urdf"))
    text = paper.read_text().replace('"../urdf/two_link.urdf"', repr(urdf).replace("'", '"'))
    (tmp_path / "base" / "scene.toml").write_text(text)
    _write(tmp_path / "base", 'trials = 30\nscene = "scene.toml"\n[agent]\ngamma = 0.9\n', "c.toml")
    (tmp_path / "sweeps").mkdir()
    text = 'config = "../base/c.toml"\n[grid]\nexperiment = ["ahc-pos", "q-tor"]\n'
    sweep = load_sweep(_write(tmp_path / "sweeps", text))
    assert sweep.seeds == (0,)
    for point, experiment in zip(sweep.points, ("ahc-pos", "q-tor"), strict=True):
        assert point.config.experiment == experiment
        assert point.config.control == ("position" if experiment == "ahc-pos" else "torque")
        assert point.config.trials == 30 and point.config.agent.gamma == 0.9
        assert point.config.scene == str(tmp_path / "base" / "scene.toml")


@pytest.mark.parametrize(
    ("text", "base", "message"),
    [
        ('config = "nowhere.toml"', None, "config: {dir}/nowhere.toml: file not found"),
        ('config = ""', None, "config: expected a table of overrides or the path"),
        ("config = 3", None, "config: expected a table of overrides or the path"),
        ('config = "b.toml"', "trials = [", "config: {dir}/b.toml: invalid TOML"),
        ('config = "b.toml"', "agent.betta = 1.0", "config: {dir}/b.toml: agent.betta: unknown"),
        ('config = "b.toml"', "trials = 0", "config: {dir}/b.toml: trials: must be >= 1"),
        ('config = "b.toml"', "[grid]", "config: {dir}/b.toml: grid: unknown key"),
        (
            'config = "b.toml"',
            'experiment = "sarsa"',
            "config: {dir}/b.toml: experiment: must be one of",
        ),
        (
            'config = "b.toml"\nexperiment = "q-pos"',
            'experiment = "ahc-pos"',
            "experiment: 'q-pos' differs from the experiment 'ahc-pos' of the config file",
        ),
        (
            'config = "b.toml"\n[grid]\nexperiment = ["ahc-pos", "q-pos"]',
            'experiment = "ahc-pos"',
            "grid.experiment: the config file {dir}/b.toml sets experiment = 'ahc-pos'",
        ),
    ],
)
def test_bad_config_files(tmp_path, text, base, message):
    if base is not None:
        _write(tmp_path, base, "b.toml")
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_sweep(path)
    assert str(info.value).startswith(f"{path}: ")
    assert message.format(dir=tmp_path.resolve()) in str(info.value)


def test_address_needs_the_ray_backend(tmp_path, capsys):
    path = _write(tmp_path, TINY)
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--address", "auto", "--out", str(out)]) == 2
    assert "--address auto: a Ray address needs --backend ray" in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(ConfigError, match="--address"):
        run_sweep(load_sweep(path), out, address="auto", log=lambda line: None)


def test_failing_point_is_recorded(tmp_path, capsys):
    """A point that fails while it trains (a step size so large that the actor's output
    overflows) is recorded as failed, and the others run."""
    path = _write(
        tmp_path,
        'seeds = 1\n[config]\ntrials = 10\ncycles = 1\n[grid]\n"agent.alpha" = [0.1, 1e300]\n',
    )
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "2"]) == 1
    captured = capsys.readouterr()
    assert "1 point(s) failed: p001" in captured.err
    with open(out / "sweep.csv", newline="") as fh:
        rows = {r["point"]: r for r in csv.DictReader(fh)}
    assert rows["p000"]["status"] == "done" and rows["p000"]["error"] == ""
    assert rows["p001"]["status"] == "failed"
    assert rows["p001"]["error"] == "ValueError: action contains NaN or infinity"
    assert rows["p001"]["final_successes"] == ""
    assert "action contains NaN" in (out / "p001" / "error.txt").read_text()
    assert (out / "p000" / "summary.json").is_file()
    summary = (out / "summary.md").read_text()
    assert "Failed points" in summary and "p001 agent.alpha=" in summary


def test_a_missing_scene_is_refused_before_any_point_runs(tmp_path, capsys):
    """The scene's arm picks the preset, so a missing scene stops the sweep at once."""
    path = _write(
        tmp_path, 'seeds = 1\n[config]\ntrials = 10\n[grid]\nscene = ["", "missing.toml"]\n'
    )
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "missing.toml: file not found" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("colour = 1", "colour: unknown key"),
        ('metric = "final_sucesses"', "metric: unknown metric 'final_sucesses'"),
        ('metric = "cycle_to_120"', "metric: 'cycle_to_120'"),
        ('mode = "best"', "mode: must be 'max' or 'min'"),
        ('experiment = "sarsa"', "experiment: must be one of"),
        ("seeds = [0, 2]", "seeds: must be consecutive"),
        ("seeds = 0", "seeds: a count must be 1 to 4096"),
        ("samples = 3", "samples: more than 1 sample needs a [random] table"),
        ("[config]\ntrials = 0", "config.trials: must be >= 1"),
        ("[config]\nagent.betta = 1.0", "config.agent.betta: unknown key"),
        ("[config]\nseeds = 2", "config.seeds: set it with the top-level `seeds` key"),
        ('[grid]\n"agent.betaa" = [0.1]', "grid.agent.betaa = 0.1: agent.betaa: unknown key"),
        ("[grid]\nagent.beta = [0.1, -1.0]", "grid.agent.beta = -1.0: agent.beta: must be >= 0"),
        ('[grid]\n"agentt.beta" = [0.1]', "grid.agentt.beta = 0.1: agentt: unknown key"),
        ('[grid]\n"agent.beta" = 0.1', "grid.agent.beta: expected a non-empty list"),
        ('[grid]\nexperiment = ["ahc-pos", "sarsa"]', "grid.experiment = 'sarsa'"),
        ("[grid]\nseed = [1, 2]", "grid.seed: set the seeds with the top-level `seeds` key"),
        ('[random]\n"agent.beta" = {low = 1, high = 0}', "random.agent.beta: low must be < high"),
        (
            '[random]\n"agent.beta" = {low = 0.0, high = 1.0, log = true}',
            "random.agent.beta.low: must be > 0 with log = true",
        ),
        ('[random]\n"agent.beta" = {low = 0.1, high = 1, lg = 1}', "random.agent.beta.lg"),
        ('[random]\n"agent.beta" = 0.1', "random.agent.beta: expected a table"),
        (
            '[grid]\n"agent.beta" = [0.1]\n[random]\n"agent.beta" = {low = 0.1, high = 1}',
            "random.agent.beta: also swept in [grid]",
        ),
        ("[grid\n", "invalid TOML"),
    ],
)
def test_bad_sweep_files(tmp_path, text, message):
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_sweep(path)
    assert str(info.value).startswith(f"{path}: ")
    assert message in str(info.value)


def test_bad_sweep_file_on_the_command_line(tmp_path, capsys):
    path = _write(tmp_path, '[grid]\n"agent.betaa" = [0.1]\n')
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "grid.agent.betaa" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_ray_missing_says_how_to_install(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    path = _write(tmp_path, TINY)
    assert main(["sweep", str(path), "--backend", "ray", "--out", str(tmp_path / "o")]) == 2
    assert "pip install 'armrl[ray]'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_random_samples_are_reproducible(tmp_path):
    text = (
        'samples = 4\nrandom_seed = 3\n[grid]\nexperiment = ["ahc-pos", "q-pos"]\n'
        '[random]\n"agent.beta" = {low = 1e-4, high = 1e-2, log = true}\n'
        "agent.gamma = {low = 0.9, high = 0.99}\n"
    )
    sweep = parse_sweep(tomllib.loads(text), tmp_path / "r.toml")
    again = parse_sweep(tomllib.loads(text), tmp_path / "r.toml")
    assert len(sweep.points) == 8 and sweep.points == again.points
    assert sweep.keys == ("experiment", "agent.beta", "agent.gamma")
    assert sweep.log_keys == {"agent.beta"}
    for point in sweep.points:
        assert point.config.experiment == point.params["experiment"]
        assert 1e-4 <= point.config.agent.beta <= 1e-2
        assert 0.9 <= point.config.agent.gamma <= 0.99
    betas = {p.params["agent.beta"] for p in sweep.points}
    assert len(betas) == 8


def test_metrics():
    rows = [
        {"seed": s, "cycle": c, "successes": n, "mean_steps": 10.0 + c}
        for s, counts in ((0, (10, 95, 99)), (1, (10, 50, 80)))
        for c, n in enumerate(counts, 1)
    ]
    res = seed_results(rows, "cycle_to_90", trials=100)
    assert res[0] == {"cycle_to_90": 2.0, "final_successes": 99.0, "final_steps": 13.0}
    assert math.isinf(res[1]["cycle_to_90"])
    assert seed_results(rows, "mean_successes", 100)[1]["mean_successes"] == pytest.approx(140 / 3)
