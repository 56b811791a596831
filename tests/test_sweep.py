"""Tests of ``armrl sweep`` (:mod:`armrl.sweep`).

* A real local Ray instance (2 CPUs) runs a tiny sweep; its ``sweep.csv`` and every
  point's ``metrics.csv`` are byte for byte those of the ``local`` backend (process
  pool), and a point cut back to an unfinished checkpoint resumes on Ray to the same
  numbers.
* Resume after an interrupted sweep reruns nothing that had finished (files untouched,
  by their modification times), resumes an unfinished point from its checkpoint and
  reruns a deleted one, to exactly the numbers of the uninterrupted sweep.
* A point that fails at run time (a scene file that does not exist) is recorded in
  ``sweep.csv``, ``summary.md`` and its ``error.txt``; the other points finish and the
  command exits 1.
* Bad sweep files get errors naming the key; ``--backend ray`` without Ray says how to
  install it and exits 2.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import shutil
import sys
import tomllib
from pathlib import Path

import pytest

from armrl.cli import main
from armrl.errors import ConfigError
from armrl.runs import train_run
from armrl.sweep import load_sweep, parse_sweep, run_sweep, seed_results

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
            for name in ("metrics.csv", "checkpoint.npz", "agents.npz"):
                assert (out / point.id / name).read_bytes() == (
                    local / point.id / name
                ).read_bytes(), (point.id, name)
        _cut_back(sweep, out, "p002", tmp_path)
        lines = []
        run_sweep(sweep, out, backend="ray", resume=True, log=lines.append)
        assert any("p002" in line and "resuming after cycle 1" in line for line in lines)
        assert (out / "p002" / "metrics.csv").read_bytes() == (
            local / "p002" / "metrics.csv"
        ).read_bytes()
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
        for name in ("metrics.csv", "checkpoint.npz", "agents.npz"):
            assert (out / pid / name).read_bytes() == (local / pid / name).read_bytes()
        assert (out / pid / "summary.json").is_file()
    assert (out / "sweep.csv").read_text() == (local / "sweep.csv").read_text()

    other = load_sweep(_write(tmp_path, TINY.replace("trials = 20", "trials = 21"), "b.toml"))
    with pytest.raises(ConfigError, match="points differ"):
        run_sweep(other, out, resume=True, log=lambda line: None)


def test_failing_point_is_recorded(tmp_path, capsys):
    path = _write(
        tmp_path,
        'seeds = 1\n[config]\ntrials = 10\ncycles = 1\n[grid]\nscene = ["", "missing.toml"]\n',
    )
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "2"]) == 1
    captured = capsys.readouterr()
    assert "1 point(s) failed: p001" in captured.err
    assert "FAILED: SceneError" in captured.out
    with open(out / "sweep.csv", newline="") as fh:
        rows = {r["point"]: r for r in csv.DictReader(fh)}
    assert rows["p000"]["status"] == "done" and rows["p000"]["error"] == ""
    assert rows["p001"]["status"] == "failed"
    assert "missing.toml: file not found" in rows["p001"]["error"]
    assert rows["p001"]["final_successes"] == ""
    assert "SceneError" in (out / "p001" / "error.txt").read_text()
    assert (out / "p000" / "summary.json").is_file()
    summary = (out / "summary.md").read_text()
    assert "Failed points" in summary and "p001 scene=missing.toml" in summary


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
