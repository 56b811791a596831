"""armrl baseline: SB3 runs written as armrl train's run files, read by armrl evaluate."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from armrl.cli import main  # noqa: E402
from armrl.errors import ConfigError  # noqa: E402
from armrl.tools.baseline import (  # noqa: E402
    BaselineConfig,
    Tally,
    is_baseline,
    parse_setting,
    read_baseline,
    sb3_kwargs,
)
from armrl.train.runs import read_metrics  # noqa: E402
from armrl.train.trainer import METRIC_COLUMNS  # noqa: E402


def test_baseline_writes_run_files_that_evaluate_reads(tmp_path, capsys):
    out = tmp_path / "ppo"
    args = ["baseline", "ppo", "--control", "position", "--steps", "2000", "--seeds", "2",
            "--lanes", "4", "--trials", "400", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    config = read_baseline(out)
    assert is_baseline(out) and config.experiment == "ppo-pos" and config.seeds == 2
    assert tomllib.loads((out / "config.toml").read_text())["algorithm"] == "ppo"
    rows = read_metrics(out)
    assert (
        rows
        and set(METRIC_COLUMNS) <= set(rows[0])
        and {"env_steps", "wall_seconds"} <= set(rows[0])
    )
    for seed in (0, 1):
        mine = [r for r in rows if r["seed"] == seed]
        assert [r["cycle"] for r in mine] == list(range(1, len(mine) + 1))
        for r in mine:  # each row is exactly its trials, counted by their ends
            ends = (
                r["successes"] + r["collisions"] + r["joint_limits"] + r["timeouts"] + r["blowups"]
            )
            assert ends == r["trials"] == 400
            assert r["mean_steps"] == pytest.approx(r["steps"] / 400, rel=1e-5)
            assert np.isfinite(r["v_start"]) and r["collision_reward"] <= 0
        assert np.all(np.diff([r["env_steps"] for r in mine]) > 0)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["algorithm"] == "ppo" and set(summary["seeds"]) == {"0", "1"}
    assert summary["seeds"]["0"]["env_steps_per_second"] > 0
    assert (out / "model-seed0.zip").is_file() and (out / "model-seed1.zip").is_file()
    capsys.readouterr()
    assert main(["evaluate", str(out), "--trials", "40"]) == 0
    text = capsys.readouterr().out
    assert "ppo-pos: 2 SB3 model(s), 40 trials each" in text and "greedy" in text
    # armrl compare reads it beside a CMAC run, and evaluates both greedily
    cmac = tmp_path / "cmac"
    assert main(["train", "q-pos", "--cycles", "2", "--trials", "200", "--seeds", "2",
                 "--out", str(cmac)]) == 0  # fmt: skip
    capsys.readouterr()
    assert main(["compare", str(cmac), str(out), "--out", str(tmp_path / "cmp"),
                 "--greedy-trials", "20"]) == 0  # fmt: skip
    text = (tmp_path / "cmp" / "compare.md").read_text()
    assert "| q-pos | 2 |" in text and "| ppo-pos | 2 |" in text
    assert (tmp_path / "cmp" / "compare.png").stat().st_size > 10_000
    # a second run into the same folder needs --force, and --force replaces it
    assert main(args) == 2
    assert main([*args, "--force", "--seeds", "1"]) == 0
    assert not (out / "model-seed1.zip").exists()


def test_tally_splits_a_step_across_rows():
    config = BaselineConfig(trials=3)
    tally = Tally(config, seed=0, started=0.0)
    info = {"event": "goal", "steps": 4}
    obs = np.zeros((5, 4))
    tally.add(np.ones(5, dtype=bool), np.ones(5), [info] * 5, 10, obs, lambda o: np.ones(len(o)))
    assert len(tally.rows) == 1 and tally.rows[0]["successes"] == 3
    assert sum(tally.counts.values()) == 2 and len(tally.starts) == 2  # the next row's


def test_bad_settings_and_foreign_folders_are_refused_before_any_work(tmp_path, capsys):
    assert main(["baseline", "sac", "--seeds", "100", "--out", str(tmp_path / "a")]) == 2
    assert "seeds" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()
    out = tmp_path / "b"
    out.mkdir()
    (out / "model-seed0.zip").write_bytes(b"x")
    (out / "notes.txt").write_text("mine")
    assert main(["baseline", "ppo", "--steps", "10", "--out", str(out), "--force"]) == 2
    assert (out / "model-seed0.zip").exists() and "Nothing was deleted" in capsys.readouterr().err


def test_settings_override_the_set_and_name_what_is_wrong(tmp_path, capsys):
    """``--sb3 KEY=VALUE`` goes over the hyperparameter set into SB3's arguments, is
    recorded in config.toml, and a bad one is refused before any work, naming it."""
    config = BaselineConfig(
        algorithm="ppo",
        hyperparameters="zoo",
        settings=("gamma=0.98", "policy_kwargs={net_arch=[32, 32]}"),
    )
    kwargs = sb3_kwargs(config)
    assert kwargs["gamma"] == 0.98 and kwargs["n_steps"] == 512  # the rest stays RL-Zoo's
    assert kwargs["policy_kwargs"] == {"net_arch": [32, 32]}
    assert parse_setting(" n_steps = 1024") == ("n_steps", 1024)
    for bad in ("gamma", "=1", "gamma=0.9.8", "2x=1"):
        with pytest.raises(ConfigError, match="settings: .*expected KEY=VALUE"):
            parse_setting(bad)
    with pytest.raises(ConfigError, match="settings: 'gama' is not an argument of SB3's PPO"):
        sb3_kwargs(BaselineConfig(algorithm="ppo", settings=("gama=0.9",)))
    out = tmp_path / "bad"
    assert main(["baseline", "ppo", "--sb3", "gama=0.9", "--out", str(out)]) == 2
    assert "'gama' is not an argument" in capsys.readouterr().err and not out.exists()
    out = tmp_path / "td3"
    args = ["baseline", "td3", "--steps", "300", "--trials", "20", "--lanes", "1", "--out",
            str(out), "--sb3", "learning_starts=50", "--sb3", "action_noise_std=0.2"]  # fmt: skip
    assert main(args) == 0
    assert "learning_starts=50, action_noise_std=0.2" in capsys.readouterr().out
    assert read_baseline(out).settings == ("learning_starts=50", "action_noise_std=0.2")
    assert read_baseline(out).label == "td3-tor (default, learning_starts=50, action_noise_std=0.2)"
    assert BaselineConfig(algorithm="ppo", control="position").label == "ppo-pos"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sb3_kwargs"]["learning_starts"] == "50"
    assert "NormalActionNoise" in summary["sb3_kwargs"]["action_noise"]
