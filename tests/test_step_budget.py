"""A budget of env steps a seed (``armrl train --steps``): each seed stops after the cycle
in which it reaches it, untouched by the seeds that train on, and a resumed run goes on
exactly."""

from __future__ import annotations

import json
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest

from armrl.cli import main
from armrl.errors import ConfigError
from armrl.tools.sweep.spec import load_sweep
from armrl.train.runs import read_config, read_metrics

BASE = ["q-pos", "--trials", "20", "--threads", "1"]
STEPS = 400


def _train(out: Path, *extra: str) -> None:
    assert main(["train", *BASE, *extra, "--out", str(out)]) == 0


def _per_seed(run: Path) -> dict[int, list[dict]]:
    rows: dict[int, list[dict]] = {}
    for row in read_metrics(run):
        rows.setdefault(int(row["seed"]), []).append(row)
    return rows


@pytest.fixture(scope="module")
def budget_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("steps") / "run"
    _train(out, "--cycles", "50", "--seeds", "3", "--steps", str(STEPS))
    return out


def test_each_seed_stops_after_the_cycle_that_reaches_its_budget(budget_run, capsys):
    rows = _per_seed(budget_run)
    assert sorted(rows) == [0, 1, 2]
    for seed_rows in rows.values():
        steps = np.cumsum([int(r["steps"]) for r in seed_rows])
        assert steps[-1] >= STEPS and (len(steps) == 1 or steps[-2] < STEPS)
        assert [r["cycle"] for r in seed_rows] == list(range(1, len(seed_rows) + 1))
    summary = json.loads((budget_run / "summary.json").read_text())
    assert summary["cycles"] == max(len(r) for r in rows.values())
    assert summary["total_steps"] == sum(int(r["steps"]) for v in rows.values() for r in v)
    for seed, seed_rows in rows.items():  # a seed's final block: its last row, its totals
        final = summary["final"][str(seed)]
        assert final["successes"] == seed_rows[-1]["successes"]
        assert final["cycles"] == len(seed_rows)
        assert final["env_steps"] == sum(int(r["steps"]) for r in seed_rows)
    assert read_config(budget_run).steps == STEPS
    assert len({len(r) for r in rows.values()}) > 1, "the seeds should stop at different cycles"


def test_a_seed_trains_as_it_would_alone(budget_run, tmp_path):
    """Lane k of the budget run equals seed k trained alone to its own last cycle: rows
    and learner, so the lanes that train on never touch one that has stopped."""
    rows = _per_seed(budget_run)
    with np.load(budget_run / "agents.npz") as data:
        together = {k: data[k] for k in data.files}
    for lane, seed in enumerate(sorted(rows)):
        alone = tmp_path / f"seed{seed}"
        _train(alone, "--cycles", str(len(rows[seed])), "--seed", str(seed))
        assert read_metrics(alone) == rows[seed]
        with np.load(alone / "agents.npz") as data:
            for key in ("weights", "rng", "queue_idx", "queue_extra", "queue_len", "seeds"):
                np.testing.assert_array_equal(data[key][0], together[key][lane], err_msg=key)


def test_a_resumed_budget_run_goes_on_exactly(budget_run, tmp_path, capsys):
    part = tmp_path / "part"
    _train(part, "--cycles", "1", "--seeds", "3", "--steps", str(STEPS))
    assert main(["train", "--resume", str(part), "--cycles", "50"]) == 0
    assert read_metrics(part) == read_metrics(budget_run)
    with np.load(part / "agents.npz") as a, np.load(budget_run / "agents.npz") as b:
        np.testing.assert_array_equal(a["weights"], b["weights"])
    capsys.readouterr()
    assert main(["train", "--resume", str(part), "--cycles", "50"]) == 0
    assert f"has done its {STEPS} env steps a seed: nothing left to do" in capsys.readouterr().out
    # a budget that cannot be is refused, naming the key, and the run is left as it was
    before = (part / "config.toml").read_text()
    assert main(["train", "--resume", str(part), "--steps", "-5"]) == 2
    assert "steps" in capsys.readouterr().err and (part / "config.toml").read_text() == before
    # a larger budget trains every seed on, as a run given it from the start: each seed's
    # cycles are its own, without the gaps of the cycles it sat out
    assert main(["train", "--resume", str(part), "--cycles", "50", "--steps", "900"]) == 0
    fresh = tmp_path / "fresh"
    _train(fresh, "--cycles", "50", "--seeds", "3", "--steps", "900")
    assert _per_seed(part) == _per_seed(fresh)  # in the file, in the order they were trained
    with np.load(part / "agents.npz") as a, np.load(fresh / "agents.npz") as b:
        np.testing.assert_array_equal(a["weights"], b["weights"])
    assert read_config(part).steps == 900
    summary = json.loads((part / "summary.json").read_text())
    assert summary["cycles"] == json.loads((fresh / "summary.json").read_text())["cycles"]


def test_cycles_cap_each_seed_and_say_who_fell_short(tmp_path, capsys):
    out = tmp_path / "run"
    _train(out, "--cycles", "2", "--seeds", "2", "--steps", "100000")
    assert [(r["seed"], r["cycle"]) for r in read_metrics(out)] == [(0, 1), (1, 1), (0, 2), (1, 2)]
    assert "2 of 2 seed(s) (0, 1) ended at --cycles 2 short of --steps 100000" in (
        capsys.readouterr().out
    )


def test_without_a_budget_every_seed_trains_every_cycle(tmp_path):
    out = tmp_path / "run"
    _train(out, "--cycles", "2", "--seeds", "2")
    assert [(r["seed"], r["cycle"]) for r in read_metrics(out)] == [(0, 1), (1, 1), (0, 2), (1, 2)]


def test_sweeps_refuse_a_budget_of_steps(tmp_path):
    for text, key in (
        ("[config]\nsteps = 1000\n", "config.steps"),
        ("[grid]\nsteps = [1000, 2000]\n", "grid.steps"),
        ("[random.steps]\nlow = 1\nhigh = 2\n", "random.steps"),
    ):
        path = tmp_path / "sweep.toml"
        path.write_text('experiment = "q-pos"\n' + text)
        with pytest.raises(ConfigError, match=key):
            load_sweep(path)
    (tmp_path / "base.toml").write_text("steps = 1000\n")  # from a config file: named
    path.write_text('experiment = "q-pos"\nconfig = "base.toml"\n')
    with pytest.raises(ConfigError, match="base.toml: steps: a sweep's budget is its cycles"):
        load_sweep(path)


def test_a_checkpoint_written_before_the_budget_existed_resumes(tmp_path):
    """A checkpoint's configuration without ``steps`` (armrl before the key) resumes as
    one of no budget, and its config.toml keeps the key from then on."""
    run, whole = tmp_path / "old", tmp_path / "whole"
    _train(run, "--cycles", "1", "--seeds", "2")
    _train(whole, "--cycles", "2", "--seeds", "2")
    path = run / "checkpoint.npz"
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    config = json.loads(str(arrays["config"]))
    del config["steps"]
    arrays["config"] = np.array(json.dumps(config))
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    assert main(["train", "--resume", str(run), "--cycles", "2"]) == 0
    assert read_metrics(run) == read_metrics(whole)
    assert tomllib.loads((run / "config.toml").read_text())["steps"] == 0


def test_each_seed_counts_its_own_cycles_when_they_differ(budget_run, tmp_path, capsys):
    """Seeds that stopped at different cycles: --cycles caps each seed, with a raised
    budget or with none (``--steps 0``), and the seeds it cut short are named."""
    stopped = [len(rows) for rows in _per_seed(budget_run).values()]
    assert len(set(stopped)) > 1
    cap = max(stopped) + 1
    for steps in ("100000", "0"):
        run = tmp_path / f"steps{steps}"
        shutil.copytree(budget_run, run)
        capsys.readouterr()
        assert main(["train", "--resume", str(run), "--steps", steps, "--cycles", str(cap)]) == 0
        assert [len(rows) for rows in _per_seed(run).values()] == [cap] * 3
        said = capsys.readouterr().out
        assert ("3 of 3 seed(s) (0, 1, 2) ended at --cycles" in said) == (steps != "0")


def test_threads_change_no_seed_that_sits_cycles_out(budget_run, tmp_path):
    out = tmp_path / "threads"
    assert main(["train", "q-pos", "--trials", "20", "--threads", "2", "--cycles", "50",
                 "--seeds", "3", "--steps", str(STEPS), "--out", str(out)]) == 0  # fmt: skip
    assert read_metrics(out) == read_metrics(budget_run)
    with np.load(out / "agents.npz") as a, np.load(budget_run / "agents.npz") as b:
        np.testing.assert_array_equal(a["weights"], b["weights"])
