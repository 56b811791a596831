"""Any planar arm, end to end: the shipped three-link arm and scene.

``armrl train ahc-tor --scene scenes/three_link.toml`` must learn: the 6-D state
goes through hashed CMACs (1 + 2n = 7 of them for AHC), the simulator and the
collision checker handle three links, the multi-link preset is chosen for the arm
(16 tilings, gamma 0.98: docs/learning.md), and the learner goes from about 2 % to
over 80 % successes in 8 cycles of 10,000 trials, held against its untrained self
from the same seeded starts.  It needs that budget: for the first 10,000 trials nearly
every trial ends at a joint limit (mostly joint 3's) and successes barely grow.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from armrl.cli import main
from armrl.model.scene import load_scene
from armrl.train.presets import preset
from armrl.train.runs import load_run
from armrl.train.trainer import Trainer, evaluate

SCENE = Path(__file__).resolve().parents[1] / "scenes" / "three_link.toml"


def test_three_link_scene_and_agents_have_the_n_link_shapes():
    scene = load_scene(SCENE)
    assert scene.arm.n_joints == 3
    ahc = Trainer(preset("ahc-tor", seeds=2, trials=1, scene=str(SCENE))).agent
    q = Trainer(preset("q-pos", seeds=2, trials=1, scene=str(SCENE))).agent
    assert ahc.weights.shape[1] == 1 + 2 * 3  # V, mu_j, sigma_j
    assert q.weights.shape[1] * q.weights.shape[3] == 11 * 3  # 11 actions per joint
    assert ahc.coder.dim == 6 and ahc.coder.hashed
    assert ahc.coder.tilings == 16 and ahc.config.gamma == 0.98  # the multi-link preset


CYCLES, TRIALS, EVAL_TRIALS = 8, 10_000, 500


@pytest.mark.slow
def test_train_ahc_tor_learns_on_the_three_link_scene(tmp_path):
    out = tmp_path / "run"
    argv = [
        "train",
        "ahc-tor",
        "--scene",
        str(SCENE),
        "--cycles",
        str(CYCLES),
        "--trials",
        str(TRIALS),
        "--seeds",
        "2",
        "--out",
        str(out),
    ]
    assert main(argv) == 0
    with open(out / "metrics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))

    def column(key):  # (cycle, seed)
        return np.array(
            [[float(r[key]) for r in rows if int(r["cycle"]) == c] for c in range(1, CYCLES + 1)]
        )

    succ, steps, limits = column("successes"), column("mean_steps"), column("joint_limits")
    # measured (seeds 0, 1): successes 183, 180 of 10,000 in cycle 1, 8112, 8365 in cycle 8;
    # joint-limit endings 9099, 9095 -> 1402, 1128; steps/trial 13.5, 13.6 -> 34.7, 34.5
    assert (succ[0] < 0.05 * TRIALS).all(), succ
    assert (succ[-1] > 0.6 * TRIALS).all(), succ
    assert (succ[-1] > 10 * succ[0]).all(), succ
    assert (limits[-1] < 0.5 * limits[0]).all(), limits
    assert (steps[-1] > 1.2 * steps[0]).all(), steps

    # the trained learners against the same learners untrained, from the same seeded starts
    config, scene, trained = load_run(out)
    assert config.preset == "multi-link"  # chosen for the arm, and recorded
    untrained = Trainer(config, scene).agent
    res = {
        (name, greedy): evaluate(scene, agent, config.control, EVAL_TRIALS, greedy=greedy)
        for name, agent in (("untrained", untrained), ("trained", trained))
        for greedy in (False, True)
    }
    # exploring: measured 15, 6 successes of 500 trials untrained, 422, 420 trained
    explore_u, explore_t = res["untrained", False], res["trained", False]
    assert (explore_u["successes"] < 0.05 * EVAL_TRIALS).all(), explore_u
    assert (explore_t["successes"] > 0.4 * EVAL_TRIALS).all(), explore_t
    assert (explore_t["successes"] > 10 * np.maximum(explore_u["successes"], 1)).all()
    # crashes (obstacles and joint limits): 485, 494 of 500 untrained, 78, 78 trained
    # (collisions alone 32, 28 -> 20, 21: untrained, the arm mostly hits a joint limit first)
    crashes = {k: r["collisions"] + r["joint_limits"] for k, r in res.items()}
    assert (crashes["trained", False] < 0.5 * crashes["untrained", False]).all(), crashes
    # greedy (mu only): untrained mu = 0 holds still until the time-out; trained 467, 471
    greedy_u, greedy_t = res["untrained", True], res["trained", True]
    assert (greedy_u["successes"] == 0).all() and (greedy_u["timeouts"] == EVAL_TRIALS).all()
    assert (greedy_t["successes"] > 0.8 * EVAL_TRIALS).all(), greedy_t


def test_reproduce_and_evaluate_on_three_links(tmp_path, capsys):
    out = tmp_path / "repro"
    argv = [
        "reproduce",
        "--scene",
        str(SCENE),
        "--cycles",
        "1",
        "--trials",
        "30",
        "--seeds",
        "1",
        "--experiments",
        "ahc-tor,q-pos",
        "--out",
        str(out),
    ]
    assert main(argv) == 0
    assert "two-link arms only" in capsys.readouterr().out  # Figure 4 does not apply
    for name in ("table2.md", "table2.csv", "fig2_trajectories.png", "fig3_learning.png"):
        assert (out / name).stat().st_size > 0
    assert not (out / "fig4_value_surface.png").exists()
    assert main(["evaluate", str(out / "runs" / "q-pos"), "--trials", "5"]) == 0
