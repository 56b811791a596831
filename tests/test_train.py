"""Tests of the training loop, the run directories and the ``armrl`` command line.

* Learning: AHC-POS trained briefly on an obstacle-free scene reaches the
  destination far more often than random actions in the same number of trials
  (both the exploring and the greedy policy).
* Lanes: a lane trained beside others gives bitwise the same metric rows,
  weights, queue and random stream as the same seed trained alone; the same
  configuration trained twice gives identical results.
* ``armrl train`` writes ``config.toml``, ``metrics.csv``, ``summary.json`` and
  ``agents.npz`` (loadable without pickle), refuses to overwrite a run without
  ``--force``, applies ``--set`` overrides and rejects unknown keys naming them,
  as well as values that contradict each other or the experiment (an empty Q action
  set, a sigma floor above its cap, ``q_init`` low above high, another learner or
  control mode than the experiment's) and a missing or invalid ``--config`` file;
  ``armrl evaluate`` runs a saved run.
* Training through dynamics blow-ups (a low speed bound) keeps the weights finite.
* A saved agent reloads with :func:`armrl.train.runs.load_run` and acts exactly as the
  one that was saved, greedy and exploring.
* The presets are Table 1 of the paper.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from armrl.cli import main
from armrl.learn.agents import make_agent
from armrl.learn.qlearning import Q_POS_ACTIONS
from armrl.model.scene import DEFAULT_SCENE, data_path, load_scene
from armrl.train.checkpoint import check_finite
from armrl.train.presets import EXPERIMENTS, preset
from armrl.train.runs import load_run, read_metrics, write_agents, write_config, write_metrics
from armrl.train.trainer import METRIC_COLUMNS, Trainer, evaluate

PAPER_COLUMNS = [
    "experiment",
    "seed",
    "cycle",
    "trials",
    "successes",
    "collisions",
    "joint_limits",
    "timeouts",
    "steps",
    "mean_steps",
]


@pytest.fixture(scope="module")
def free_scene_file(tmp_path_factory) -> Path:
    """A scene with the packaged two-link arm and no obstacles."""
    path = tmp_path_factory.mktemp("scene") / "free.toml"
    urdf = data_path("urdf", "two_link.urdf")
    path.write_text(f'name = "free"\nurdf = "{urdf}"\n')
    return path


@pytest.fixture(scope="module")
def free_scene(free_scene_file):
    scene = load_scene(free_scene_file)
    assert scene.obstacles == ()
    return scene


# -- presets ---------------------------------------------------------------------------------------
def test_presets_match_table1():
    rows = {  # Table 1: beta, sigma_start; gamma 0.95, lambda 0.5, alpha 0.1 throughout
        "ahc-pos": ("ahc", "position", 0.005, 0.1),
        "ahc-tor": ("ahc", "torque", 0.5, 10.0),
        "q-pos": ("q", "position", 0.5, None),
        "q-tor": ("q", "torque", 0.5, None),
    }
    assert set(EXPERIMENTS) == set(rows)
    for name, (kind, control, beta, sigma_start) in rows.items():
        cfg = preset(name, table1=True)
        a = cfg.agent
        assert (cfg.experiment, cfg.control, a.kind) == (name, control, kind)
        assert (a.gamma, a.lam, a.beta, a.queue) == (0.95, 0.5, beta, 5)
        assert cfg.trials == 5000
        if kind == "ahc":
            assert (a.alpha, a.sigma_start) == (0.1, sigma_start)
            assert a.sigma_bounds == pytest.approx((sigma_start / 100, sigma_start))
            assert not hasattr(a, "actions")  # a Q setting: AHCConfig has no such key
        else:
            assert not hasattr(a, "alpha") and not hasattr(a, "sigma_start")
    # armrl's resolved presets differ from Table 1 only where docs/learning.md measured why
    assert preset("ahc-pos").agent.beta == 0.0005
    assert preset("ahc-tor").agent.sigma_start == 2.0
    for name in ("q-pos", "q-tor"):
        assert preset(name) == preset(name, table1=True)
    assert preset("q-pos").agent.actions == (
        -0.4,
        -0.2,
        -0.1,
        -0.05,
        -0.025,
        0.0,
        0.025,
        0.05,
        0.1,
        0.2,
        0.4,
    )
    assert preset("q-tor").agent.actions == (
        -10.0,
        -5.0,
        -2.0,
        -1.0,
        -0.5,
        0.0,
        0.5,
        1.0,
        2.0,
        5.0,
        10.0,
    )
    assert preset("q-pos", seeds=3).seeds == 3
    # the paper's trials last at most 100 steps
    assert load_scene(DEFAULT_SCENE).config.sim.max_steps == 100


# -- learning --------------------------------------------------------------------------------------
class RandomAgent:
    """Uniformly random actions from a discrete set, with the interface :func:`evaluate` uses."""

    kind = "random"

    def __init__(self, actions, batch: int, n: int, seed: int) -> None:
        self.actions, self.batch, self.n = np.asarray(actions), batch, n
        self.rng = np.zeros(batch, dtype=np.uint64)
        self._gen = np.random.default_rng(seed)

    def act(self, obs, greedy=False, active=None):
        return self._gen.choice(self.actions, size=(self.batch, self.n))


def test_training_beats_random_actions(free_scene):
    lanes, trials = 4, 100
    cfg = preset("ahc-pos", trials=500, cycles=4, seeds=lanes, seed=0)
    trainer = Trainer(cfg, free_scene)
    for _ in range(cfg.cycles):
        trainer.run_cycle()
    agent = trainer.agent
    arm = free_scene.arm
    baselines = {
        # the untrained AHC-POS agent: N(0, sigma_start) position changes
        "untrained": make_agent(cfg.agent, arm.lower, arm.upper, np.arange(lanes) + 100),
        # uniform choices from the Q-POS action set
        "uniform": RandomAgent(Q_POS_ACTIONS, lanes, arm.n_joints, seed=1),
    }
    random_best = max(
        evaluate(free_scene, b, "position", trials, greedy=False)["successes"].sum()
        for b in baselines.values()
    )
    weights, rng = agent.weights.copy(), agent.rng.copy()
    for greedy in (False, True):
        got = evaluate(free_scene, agent, "position", trials, greedy=greedy)["successes"]
        # measured (seeds 0, 10, 20, 30): random 7 % at best, trained 32-55 %; a lane may lag
        assert got.sum() >= 4 * random_best, (greedy, got, random_best)
        assert (got > 2 * random_best / lanes).sum() >= 3, (greedy, got, random_best)
    # evaluation does not learn and restores the random streams
    np.testing.assert_array_equal(agent.weights, weights)
    np.testing.assert_array_equal(agent.rng, rng)
    # training improved the success count from the first to the last cycle
    first = sum(r["successes"] for r in trainer.rows if r["cycle"] == 1)
    last = sum(r["successes"] for r in trainer.rows if r["cycle"] == cfg.cycles)
    assert last > 1.5 * first


# -- lanes and determinism -------------------------------------------------------------------------
def train(name: str, **overrides) -> Trainer:
    cfg = preset(name, **{"trials": 25, "cycles": 2, **overrides})
    trainer = Trainer(cfg)  # the paper's scene, with obstacles
    for _ in range(cfg.cycles):
        trainer.run_cycle()
    return trainer


@pytest.mark.parametrize("name", ["ahc-pos", "q-tor"])
def test_lane_independent_of_neighbours(name):
    together = train(name, seeds=3, seed=5)
    alone = train(name, seeds=1, seed=6)
    rows_together = [r for r in together.rows if r["seed"] == 6]
    assert len(rows_together) == len(alone.rows) == 2
    assert rows_together == alone.rows
    assert sum(r["collisions"] + r["joint_limits"] for r in alone.rows) > 0
    for key, value in alone.agent.state().items():
        np.testing.assert_array_equal(together.agent.state()[key][1], value[0], err_msg=key)
    # the neighbours are different learners
    assert not np.array_equal(together.agent.weights[0], together.agent.weights[1])


@pytest.mark.parametrize("name", ["q-pos", "ahc-tor"])
def test_same_config_same_results(name):
    a, b = train(name, seeds=2, seed=3), train(name, seeds=2, seed=3)
    assert a.rows == b.rows
    for key, value in a.agent.state().items():
        np.testing.assert_array_equal(b.agent.state()[key], value, err_msg=key)
    assert a.total_steps == b.total_steps == sum(r["steps"] for r in a.rows)
    for row in a.rows:
        assert row["trials"] == 25
        assert (
            row["successes"]
            + row["collisions"]
            + row["joint_limits"]
            + row["timeouts"]
            + row["blowups"]
        ) == 25


# -- the command line ------------------------------------------------------------------------------
def test_cli_train_and_evaluate(tmp_path, free_scene_file, capsys):
    out = tmp_path / "run"
    args = [
        "train",
        "ahc-pos",
        "--cycles",
        "2",
        "--trials",
        "8",
        "--seeds",
        "2",
        "--seed",
        "4",
        "--scene",
        str(free_scene_file),
        "--out",
        str(out),
        "--set",
        "agent.beta=0.001",
    ]
    assert main(args) == 0
    capsys.readouterr()
    for name in ("config.toml", "metrics.csv", "summary.json", "agents.npz"):
        assert (out / name).is_file(), name
    assert not (out / "agents.npz.tmp").exists()

    config = tomllib.loads((out / "config.toml").read_text())
    assert config["experiment"] == "ahc-pos"
    assert config["agent"]["beta"] == 0.001
    assert config["agent"]["alpha"] == 0.1
    assert (config["cycles"], config["trials"], config["seeds"], config["seed"]) == (2, 8, 2, 4)

    header = (out / "metrics.csv").read_text().splitlines()[0].split(",")
    assert header[:10] == PAPER_COLUMNS
    assert header == list(METRIC_COLUMNS)
    rows = read_metrics(out)
    assert [(r["seed"], r["cycle"]) for r in rows] == [(4, 1), (5, 1), (4, 2), (5, 2)]
    assert all(r["trials"] == 8 and r["experiment"] == "ahc-pos" for r in rows)

    summary = json.loads((out / "summary.json").read_text())
    assert summary["memory_bytes"] == 282_808
    assert summary["wall_seconds"] > 0 and summary["steps_per_second"] > 0
    assert summary["total_steps"] == sum(r["steps"] for r in rows)
    assert summary["config"]["agent"]["beta"] == 0.001
    # what the config leaves to defaults, as the learners use it (AHC-POS: sigma_start 0.1)
    resolved = summary["resolved"]
    assert resolved["alpha_per_weight"] == 0.1 / 8 and resolved["beta_per_weight"] == 0.001 / 8
    assert resolved["sigma_bounds"] == [0.1 / 100, 0.1]
    assert (resolved["tilings"], resolved["hashed"]) == (8, False)

    with np.load(out / "agents.npz", allow_pickle=False) as data:
        assert data["weights"].shape[:2] == (2, 5)
        np.testing.assert_array_equal(data["seeds"], [4, 5])
        assert str(data["kind"]) == "ahc"

    # an existing run is not overwritten without --force
    before = (out / "metrics.csv").read_text()
    assert main(args) == 2
    assert "--force" in capsys.readouterr().err
    assert (out / "metrics.csv").read_text() == before
    assert main([*args[:3], "1", *args[4:], "--force"]) == 0
    assert len(read_metrics(out)) == 2

    # unknown keys are refused, naming the key
    assert main(["train", "q-pos", "--set", "agent.nope=1", "--out", str(tmp_path / "x")]) == 2
    assert "agent.nope" in capsys.readouterr().err
    assert not (tmp_path / "x" / "config.toml").exists()

    capsys.readouterr()
    assert main(["evaluate", str(out), "--trials", "3"]) == 0
    printed = capsys.readouterr().out
    assert "greedy" in printed and "exploring" in printed
    assert main(["evaluate", str(tmp_path / "missing")]) == 2


@pytest.mark.parametrize("name", ["ahc-pos", "q-pos"])
def test_saved_agent_reloads_and_acts_identically(tmp_path, free_scene_file, free_scene, name):
    cfg = preset(name, trials=15, cycles=1, seeds=2, seed=8, scene=str(free_scene_file))
    trainer = Trainer(cfg, free_scene)
    trainer.run_cycle()
    write_config(tmp_path, cfg)
    write_metrics(tmp_path, trainer.rows)
    write_agents(tmp_path, trainer)
    config, scene, agent = load_run(tmp_path)
    assert config == cfg
    assert dataclasses.asdict(config) == dataclasses.asdict(cfg)
    assert scene.obstacles == ()
    for key, value in trainer.agent.state().items():
        np.testing.assert_array_equal(agent.state()[key], value, err_msg=key)
    rng = np.random.default_rng(9)
    arm = free_scene.arm
    explored = 0
    for _ in range(10):
        obs = np.zeros((2, 4))
        obs[:, 0::2] = rng.uniform(arm.lower, arm.upper, size=(2, 2))
        obs[:, 1::2] = rng.normal(0.0, 2.0, size=(2, 2))
        greedy = agent.act(obs, greedy=True)
        np.testing.assert_array_equal(greedy, trainer.agent.act(obs, greedy=True))
        explore = agent.act(obs)
        np.testing.assert_array_equal(explore, trainer.agent.act(obs))
        np.testing.assert_array_equal(agent.rng, trainer.agent.rng)
        explored += int((explore != greedy).sum())
    assert explored > 0  # the exploring draws were real draws


@pytest.mark.parametrize("name", ["ahc-tor", "q-tor"])
def test_training_through_blowups_keeps_the_weights_finite(tmp_path, name):
    """A speed bound of 3 rad/s makes nearly every trial a blow-up; learning goes on."""
    scene = tmp_path / "fast.toml"
    urdf = data_path("urdf", "two_link.urdf")
    scene.write_text(f'name = "fast"\nurdf = "{urdf}"\n[sim]\nmax_speed = 3.0\n')
    trainer = Trainer(preset(name, trials=40, cycles=2, seeds=2, scene=str(scene)))
    weights = trainer.agent.weights.copy()
    for _ in range(2):
        trainer.run_cycle()
        check_finite(trainer, tmp_path)  # what armrl train checks after every cycle
    assert all(row["blowups"] > 20 for row in trainer.rows), trainer.rows
    assert np.isfinite(trainer.agent.weights).all()
    assert not np.array_equal(trainer.agent.weights, weights)  # it did learn from them
    assert all(np.isfinite(row["v_start"]) for row in trainer.rows)


@pytest.mark.parametrize(
    "experiment, assignment, message",
    [
        ("q-tor", "agent.actions=[]", "agent.actions: a Q agent"),
        ("ahc-tor", "agent.sigma_min=5.0", "agent.sigma_min: the sigma floor 5 exceeds the cap 2"),
        ("ahc-tor", "agent.sigma_max=0.001", "agent.sigma_max: the sigma floor 0.02 exceeds"),
        ("q-pos", "agent.q_init=[0.5, 0.1]", "agent.q_init: low must not exceed high"),
        ("q-tor", 'agent.kind="ahc"', "agent.kind: experiment q-tor uses 'q', got 'ahc'"),
        ("ahc-pos", 'control="torque"', "control: experiment ahc-pos uses 'position'"),
    ],
)
def test_cli_refuses_inconsistent_values_naming_the_key(
    tmp_path, capsys, experiment, assignment, message
):
    out = tmp_path / "run"
    assert main(["train", experiment, "--set", assignment, "--out", str(out)]) == 2
    assert f"armrl train: error: {message}" in capsys.readouterr().err
    assert not out.exists()


def test_cli_config_file_errors_are_clear(tmp_path, capsys):
    missing = tmp_path / "missing.toml"
    assert main(["train", "q-tor", "--config", str(missing), "--out", str(tmp_path / "r")]) == 2
    assert f"armrl train: error: {missing}: file not found" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("trials = [")
    assert main(["train", "q-tor", "--config", str(bad), "--out", str(tmp_path / "r")]) == 2
    assert f"{bad}: invalid TOML" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
