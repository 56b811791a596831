"""Any planar arm, end to end: the shipped three-link arm and scene.

``armrl train ahc-tor --scene scenes/three_link.toml`` must learn: the 6-D state
goes through hashed CMACs (1 + 2n = 7 of them for AHC), the simulator and the
collision checker handle three links, and the learner improves markedly over
its first cycle.  (It learns slowly: most early trials end at a joint limit,
mostly joint 3's; see docs/scene.md.)
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from armrl.cli import main
from armrl.experiment import Trainer, preset
from armrl.scene import load_scene

SCENE = Path(__file__).resolve().parents[1] / "scenes" / "three_link.toml"


def test_three_link_scene_and_agents_have_the_n_link_shapes():
    scene = load_scene(SCENE)
    assert scene.arm.n_joints == 3
    ahc = Trainer(preset("ahc-tor", seeds=2, trials=1, scene=str(SCENE))).agent
    q = Trainer(preset("q-pos", seeds=2, trials=1, scene=str(SCENE))).agent
    assert ahc.weights.shape[1] == 1 + 2 * 3  # V, mu_j, sigma_j
    assert q.weights.shape[1] * q.weights.shape[3] == 11 * 3  # 11 actions per joint
    assert ahc.coder.dim == 6 and ahc.coder.hashed


@pytest.mark.slow
def test_train_ahc_tor_learns_on_the_three_link_scene(tmp_path):
    out = tmp_path / "run"
    argv = [
        "train",
        "ahc-tor",
        "--scene",
        str(SCENE),
        "--cycles",
        "6",
        "--trials",
        "3000",
        "--seeds",
        "2",
        "--out",
        str(out),
    ]
    assert main(argv) == 0
    with open(out / "metrics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    succ = np.array(
        [[float(r["successes"]) for r in rows if int(r["cycle"]) == c] for c in range(1, 7)]
    )  # (cycle, seed)
    steps = np.array(
        [[float(r["mean_steps"]) for r in rows if int(r["cycle"]) == c] for c in range(1, 7)]
    )
    # successes grow markedly over the first cycle's, and trials last longer in every seed
    assert succ[-1].mean() > 1.3 * succ[0].mean(), succ
    assert (steps[-1] > 1.2 * steps[0]).all(), steps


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
