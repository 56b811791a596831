"""armrl baseline: SB3 runs written as armrl train's run files, read by armrl evaluate."""

from __future__ import annotations

import json
import sys
import tempfile
import tomllib

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO, SAC  # noqa: E402
from stable_baselines3.common.vec_env import VecNormalize  # noqa: E402

from armrl.cli import main  # noqa: E402
from armrl.envs import ArmEnv  # noqa: E402
from armrl.errors import ConfigError  # noqa: E402
from armrl.model.scene import load_scene  # noqa: E402
from armrl.sb3 import make_vec_env  # noqa: E402
from armrl.tools.baseline import (  # noqa: E402
    BaselineConfig,
    Tally,
    baseline_trials,
    evaluate_baseline,
    finished_seeds,
    is_baseline,
    parse_setting,
    read_baseline,
    sb3_kwargs,
    train_baseline,
)
from armrl.tools.compare import curves  # noqa: E402
from armrl.tools.planner import evaluation_starts  # noqa: E402
from armrl.train.runs import read_metrics  # noqa: E402
from armrl.train.trainer import METRIC_COLUMNS, evaluation_rng  # noqa: E402


def test_baseline_writes_run_files_that_evaluate_reads(tmp_path, capsys, monkeypatch):
    out = tmp_path / "ppo"
    temp = tmp_path / "temp"  # SB3's default logger would make an SB3-<date> folder here
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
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
    assert summary["complete"] and finished_seeds(out) == [0, 1]
    assert summary["seeds"]["0"]["env_steps_per_second"] > 0
    assert (out / "model-seed0.zip").is_file() and (out / "model-seed1.zip").is_file()
    assert not list(temp.glob("SB3-*"))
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


def test_a_run_stopped_between_seeds_keeps_the_seeds_it_finished(tmp_path, capsys):
    """The summary is written as each seed ends: a run stopped in its second seed is
    evaluated and compared on its first, whatever rows the second had written."""
    run = tmp_path / "run"
    config = BaselineConfig(algorithm="ppo", control="position", steps=200, seeds=2, lanes=1,
                            trials=10, settings=("n_steps=64", "batch_size=32"))  # fmt: skip

    def stop(line: str) -> None:  # Ctrl-C as the first seed ends
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train_baseline(run, config, log=stop)
    summary = json.loads((run / "summary.json").read_text())
    assert not summary["complete"] and finished_seeds(run) == [0]
    rows = (run / "metrics.csv").read_text().splitlines()
    with open(run / "metrics.csv", "a") as fh:  # a row of the unfinished seed 1
        fh.write(rows[1].replace("ppo-pos,0,", "ppo-pos,1,", 1) + "\n")
    assert set(curves(run)["seeds"]) == {0}
    result = evaluate_baseline(run, 5, greedy=True)
    assert result["successes"].shape == (1,) and result["steps"][0] >= 5
    assert main(["evaluate", str(run), "--trials", "5"]) == 0
    assert "ppo-pos: 1 SB3 model(s)" in capsys.readouterr().out
    (run / "summary.json").unlink()
    with pytest.raises(ConfigError, match="no seed finished"):
        evaluate_baseline(run, 5, greedy=True)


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


def test_an_evaluation_env_meets_a_cmac_seeds_starts():
    """An ArmEnv given ``evaluation_rng(seed, k)`` starts its trials where seed ``k`` of a
    CMAC run's evaluation starts them, in order, past a refill of the start buffer."""
    scene = load_scene(None)
    for k in (0, 3):
        env = ArmEnv(scene)
        env.np_random = evaluation_rng(7, k)
        starts = [env.reset()[0][0::2] for _ in range(100)]
        np.testing.assert_array_equal(starts, evaluation_starts(scene, 100, seed=7, lane=k))


def test_sac_runs_and_evaluate_gives_model_k_seed_ks_starts(tmp_path, capsys):
    """A SAC run's rows carry its critic's values; ``evaluate_baseline`` runs model ``k``
    from the starts of a CMAC run's seed ``k``, as a loop over those starts finds."""
    out = tmp_path / "sac"
    args = ["baseline", "sac", "--control", "position", "--steps", "300", "--seeds", "2",
            "--lanes", "1", "--trials", "20", "--out", str(out),
            "--sb3", "learning_starts=50"]  # fmt: skip
    assert main(args) == 0
    rows = read_metrics(out)
    assert rows and all(np.isfinite(r["v_start"]) for r in rows)
    trials = 25
    result = evaluate_baseline(out, trials, greedy=True, seed=7)
    scene = load_scene(None)
    lengths, model0 = set(), []
    for k in range(2):
        model, env = SAC.load(out / f"model-seed{k}.zip", device="cpu"), ArmEnv(scene, "position")
        ends = dict.fromkeys(("goal", "collision", "joint_limit", "timeout", "blowup"), 0)
        steps = 0
        for q in evaluation_starts(scene, trials, seed=7, lane=k):
            obs, info = env.reset(options={"q": q})
            while info["event"] is None:
                obs, _, _, _, info = env.step(model.predict(obs, deterministic=True)[0])
            ends[info["event"]] += 1
            steps += info["steps"]
            lengths.add(info["steps"])
            if k == 0:
                model0.append((info["steps"], info["event"]))
        counts = [result[key][k] for key in ("successes", "collisions", "joint_limits")]
        assert counts + [result["timeouts"][k], result["blowups"][k]] == list(ends.values())
        assert result["steps"][k] == steps
    assert len(lengths) > 1  # the trials differ, so the starts are told apart
    # armrl view replays model 0's greedy trials: the same starts, steps and events
    seed, recorded = baseline_trials(out, trials, seed=7)
    assert seed == 0 and len(recorded) == trials
    starts = evaluation_starts(scene, trials, seed=7, lane=0)
    for (path, event), start, mine in zip(recorded, starts, model0, strict=True):
        np.testing.assert_array_equal(path[0], start)
        assert (len(path) - 1, event) == mine  # each trial's length and end
    html = tmp_path / "replay.html"
    capsys.readouterr()
    assert main(["view", str(out), "--trials", "3", "--seed", "7", "--html", str(html)]) == 0
    assert "sac-pos: the SB3 model of seed 0, greedy, 3 trial(s)" in capsys.readouterr().out
    assert "MeshCat" in html.read_text()
    # exploring (not greedy), the policy's draws are seeded: the same twice, and not greedy
    first, again = (evaluate_baseline(out, trials, greedy=False, seed=7) for _ in range(2))
    for key in first:
        np.testing.assert_array_equal(first[key], again[key])
    assert not np.array_equal(first["steps"], result["steps"])


def test_normalize_saves_the_statistics_that_evaluate_observes_through(tmp_path, capsys):
    """``--normalize``: the rows count the env's rewards, not VecNormalize's scaled ones;
    the statistics are saved beside each model and frozen for its evaluation; ``--force``
    deletes them with the models."""
    out = tmp_path / "ppo"
    args = ["baseline", "ppo", "--control", "position", "--steps", "1500", "--seeds", "2",
            "--lanes", "1", "--trials", "20", "--hyperparameters", "zoo", "--normalize",
            "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    config = read_baseline(out)
    assert config.normalize and config.label == "ppo-pos (zoo, normalize)"
    rows = read_metrics(out)
    hits = [r["collision_reward"] for r in rows if r["collisions"] + r["joint_limits"]]
    assert hits and all(-0.30 <= x < 0 for x in hits)  # section 3's units
    trials = 15
    result = evaluate_baseline(out, trials, greedy=True, seed=7)
    scene = load_scene(None)
    for k in range(2):
        model = PPO.load(out / f"model-seed{k}.zip", device="cpu")
        stats = VecNormalize.load(str(out / f"vecnormalize-seed{k}.pkl"),
                                  make_vec_env(1, control="position"))  # fmt: skip
        assert stats.obs_rms.count > 1000  # learned while training
        env, steps = ArmEnv(scene, "position"), 0
        for q in evaluation_starts(scene, trials, seed=7, lane=k):
            obs, info = env.reset(options={"q": q})
            while info["event"] is None:
                action = model.predict(stats.normalize_obs(obs), deterministic=True)[0]
                obs, _, _, _, info = env.step(action)
            steps += info["steps"]
        assert result["steps"][k] == steps
    assert main([*args, "--force", "--seeds", "1"]) == 0
    assert (
        not (out / "vecnormalize-seed1.pkl").exists() and (out / "vecnormalize-seed0.pkl").exists()
    )
    (out / "vecnormalize-seed0.pkl").unlink()
    with pytest.raises(ConfigError, match="VecNormalize"):
        evaluate_baseline(out, 1, greedy=True)


def test_without_sb3_the_commands_say_how_to_install_it(tmp_path, monkeypatch, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.toml").write_text('algorithm = "sac"\n')
    for name in [name for name in sys.modules if name.startswith("stable_baselines3")]:
        monkeypatch.setitem(sys.modules, name, None)  # every import of SB3 fails
    monkeypatch.delitem(sys.modules, "armrl.sb3")  # so armrl.sb3 is imported afresh
    assert main(["baseline", "sac", "--out", str(tmp_path / "new")]) == 2
    assert 'pip install "armrl[sb3]"' in capsys.readouterr().err
    assert not (tmp_path / "new").exists()
    assert main(["evaluate", str(run), "--trials", "10"]) == 2
    assert 'pip install "armrl[sb3]"' in capsys.readouterr().err
