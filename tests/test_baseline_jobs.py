"""armrl baseline --jobs and armrl merge: seeds trained apart make the run they would have
made one after another."""

from __future__ import annotations

import csv
import json
import shutil

import pytest

pytest.importorskip("stable_baselines3")

from armrl.cli import main  # noqa: E402
from armrl.errors import ConfigError  # noqa: E402
from armrl.tools.baseline import BaselineConfig, evaluate_baseline, finished_seeds  # noqa: E402
from armrl.tools.baseline_jobs import merge_baselines, part_dirs, train_jobs  # noqa: E402

PPO = ["baseline", "ppo", "--control", "position", "--steps", "600", "--lanes", "2",
       "--trials", "20", "--sb3", "n_steps=64", "--sb3", "batch_size=32"]  # fmt: skip


def rows(run) -> list[dict]:
    """``metrics.csv`` as written, but for the wall times."""
    with open(run / "metrics.csv", newline="") as fh:
        return [{k: v for k, v in r.items() if k != "wall_seconds"} for r in csv.DictReader(fh)]


@pytest.fixture(scope="module")
def sequential(tmp_path_factory):
    """Seeds 0-2 trained one after another."""
    out = tmp_path_factory.mktemp("seq") / "run"
    assert main([*PPO, "--seeds", "3", "--out", str(out)]) == 0
    return out


def same_run(run, sequential) -> None:
    """``run`` is ``sequential``'s run: its configuration, rows, seeds and evaluation."""
    assert (run / "config.toml").read_text() == (sequential / "config.toml").read_text()
    assert rows(run) == rows(sequential) and len(rows(run)) > 6
    summary = json.loads((run / "summary.json").read_text())
    theirs = json.loads((sequential / "summary.json").read_text())
    assert summary["complete"] and finished_seeds(run) == [0, 1, 2]
    assert summary["config"] == theirs["config"] and summary["sb3_kwargs"] == theirs["sb3_kwargs"]
    for seed, mine in summary["seeds"].items():
        assert mine["final"] == theirs["seeds"][seed]["final"]
        assert mine["env_steps"] == theirs["seeds"][seed]["env_steps"]
    a, b = (evaluate_baseline(r, 10, greedy=True) for r in (run, sequential))
    assert {k: list(v) for k, v in a.items()} == {k: list(v) for k, v in b.items()}


def test_jobs_train_the_run_that_seeds_one_after_another_train(tmp_path, sequential, capsys):
    out = tmp_path / "jobs"
    assert main([*PPO, "--seeds", "3", "--jobs", "2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    start = "ppo-pos (default, n_steps=64, batch_size=32): 3 seed(s) x 600 env steps on 2 lanes"
    assert f"{start}, 2 at a time" in text
    assert "3 of 3 seeds done" in text
    same_run(out, sequential)
    assert json.loads((out / "summary.json").read_text())["jobs"] == 2
    assert not (out / "parts").exists() and sorted(p.name for p in out.glob("model-*")) == [
        "model-seed0.zip",
        "model-seed1.zip",
        "model-seed2.zip",
    ]


def test_runs_of_some_seeds_each_merge_into_the_whole_run(tmp_path, sequential, capsys):
    first, last = tmp_path / "s01", tmp_path / "s2"
    assert main([*PPO, "--seeds", "2", "--out", str(first)]) == 0
    assert main([*PPO, "--seed", "2", "--out", str(last)]) == 0
    out = tmp_path / "merged"
    assert main(["merge", str(last), str(first), "--out", str(out)]) == 0
    assert "seeds 0, 1, 2 of 2 runs" in capsys.readouterr().out
    same_run(out, sequential)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["merged_from"] == [str(last), str(first)]
    # what does not make one run is refused, naming why
    assert main(["merge", str(first), str(sequential), "--out", str(tmp_path / "x")]) == 2
    assert "seed(s) 0, 1 are in another part too" in capsys.readouterr().err
    assert main(["merge", str(first), str(out), "--out", str(out)]) == 2
    assert "is, holds or is inside one of the runs merged" in capsys.readouterr().err
    assert main(["merge", str(first), str(last), "--out", str(first / "in"), "--force"]) == 2
    assert main(["merge", str(first / ".."), "--out", str(first), "--force"]) == 2
    assert "one of the runs merged" in capsys.readouterr().err and finished_seeds(first) == [0, 1]
    assert main(["merge", str(first), str(last), "--out", str(out)]) == 2
    assert "add --force" in capsys.readouterr().err
    assert main(["merge", str(first), str(sequential), "--out", str(out), "--force"]) == 2
    assert "in another part too" in capsys.readouterr().err
    same_run(out, sequential)  # --force deleted nothing, the parts being refused first
    assert main(["merge", str(first), str(tmp_path), "--out", str(tmp_path / "x")]) == 2
    assert "not a run directory of armrl baseline" in capsys.readouterr().err
    gap = tmp_path / "s4"
    assert main([*PPO, "--seed", "4", "--out", str(gap)]) == 0
    with pytest.raises(ConfigError, match="the seeds 0, 1, 4 have a gap"):
        merge_baselines([first, gap], tmp_path / "x")
    other = tmp_path / "t2"
    assert main([*PPO, "--seed", "2", "--control", "torque", "--out", str(other)]) == 0
    with pytest.raises(ConfigError, match="its control, max_torque differ from"):
        merge_baselines([first, other], tmp_path / "x")
    summary = json.loads((first / "summary.json").read_text())
    del summary["complete"]  # as a summary written before the key existed
    (first / "summary.json").write_text(json.dumps(summary))
    merge_baselines([first, last], tmp_path / "old")
    assert finished_seeds(tmp_path / "old") == [0, 1, 2]
    del summary["seeds"]["1"]  # as a run stopped in its second seed
    (first / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(ConfigError, match="stopped before its last seed ended"):
        merge_baselines([first, last], tmp_path / "x")
    assert not (tmp_path / "x").exists()


def test_a_jobs_run_stopped_keeps_the_seeds_it_finished(tmp_path, capsys):
    """Ctrl-C as the first seed ends (one job, two seeds): the run holds that seed and
    evaluates on it, and ``--force`` deletes it with the parts left behind."""
    out = tmp_path / "run"
    config = BaselineConfig(algorithm="ppo", control="position", steps=200, seeds=2, lanes=1,
                            trials=10, settings=("n_steps=64", "batch_size=32"))  # fmt: skip

    def stop(line: str) -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train_jobs(out, config, 1, log=stop)
    summary = json.loads((out / "summary.json").read_text())
    assert not summary["complete"] and finished_seeds(out) == [0]
    assert evaluate_baseline(out, 3, greedy=True)["steps"].shape == (1,)
    assert part_dirs(out)[0].name == "seed-0"  # and seed 1's, if its worker had begun
    args = [*PPO, "--seeds", "1", "--out", str(out), "--force"]
    for stray in (out / "parts" / "notes.txt", part_dirs(out)[-1] / "notes.txt"):
        stray.write_text("mine")
        assert main(args) == 2 and "not only parts" in capsys.readouterr().err
        assert (out / "model-seed0.zip").exists()  # nothing was deleted
        assert (part_dirs(out)[0] / "model-seed0.zip").exists()
        stray.unlink()
    linked = tmp_path / "elsewhere"  # a part that is a link is not one
    shutil.copytree(part_dirs(out)[0], linked)
    (out / "parts" / "seed-9").symlink_to(linked)
    assert main(args) == 2 and "seed-9, not only parts" in capsys.readouterr().err
    assert (linked / "model-seed0.zip").exists()
    (out / "parts" / "seed-9").unlink()
    assert main(args) == 0
    assert not (out / "parts").exists() and finished_seeds(out) == [0]


def test_force_deletes_a_models_temporary_file_but_not_a_folder_named_as_a_model(tmp_path, capsys):
    out = tmp_path / "run"
    args = [*PPO, "--seeds", "1", "--out", str(out)]
    assert main(args) == 0
    (out / "model-seed5.zip").mkdir()
    assert main([*args, "--force"]) == 2
    assert "holds model-seed5.zip." in capsys.readouterr().err
    assert (out / "config.toml").exists() and (out / "model-seed0.zip").exists()
    (out / "model-seed5.zip").rmdir()
    (out / "model-seed0.zip.tmp").write_bytes(b"left by a kill during a merge's copy")
    assert main([*args, "--force"]) == 0
    assert not (out / "model-seed0.zip.tmp").exists() and (out / "model-seed0.zip").exists()
