"""Real planar URDFs as packages ship them, from file to trained agent (issue 14).

PyBullet's bundled ``pendulum5.urdf`` (five ``continuous`` joints about world x, point
masses, no torque limits) and ``TwoJointRobot_w_fixedJoints.urdf`` (a horizontal arm with
fixed joints mid-chain), and example-robot-data's ``double_pendulum_simple.urdf``
(a vertical plane, revolute limits ``0 0``, ``effort="0"``) go through the whole pipeline:
``info``, ``train`` (all four experiments, a few trials each), ``evaluate``,
``crosscheck`` against PyBullet (and MuJoCo, if installed) under gravity, and
``view --html``.  Each scene is written here: the destination a point the arm reaches,
``sim.max_torque`` for the joints whose URDF gives none.
"""

from __future__ import annotations

import json
import sysconfig
import warnings
from pathlib import Path

import numpy as np
import pybullet_data
import pytest
import tomli_w

import armrl
from armrl.cli import main

ERD = (
    Path(sysconfig.get_paths()["purelib"])
    / "cmeel.prefix/share/example-robot-data/robots/double_pendulum_description/urdf"
)
ARMS = {
    "pendulum5": Path(pybullet_data.getDataPath()) / "pendulum5.urdf",
    "two_joint_robot": Path(pybullet_data.getDataPath()) / "TwoJointRobot_w_fixedJoints.urdf",
    "double_pendulum_simple": ERD / "double_pendulum_simple.urdf",
}
EXPECTED = {  # joints, joints without limits, plane normal (world), gravity in the plane
    "pendulum5": (5, 5, [1.0, 0.0, 0.0], [0.0, -9.81]),
    "two_joint_robot": (2, 0, [0.0, 0.0, 1.0], [0.0, 0.0]),
    "double_pendulum_simple": (2, 2, [1.0, 0.0, 0.0], [0.0, -9.81]),
}


def _load(path: Path) -> armrl.Arm:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # damping ignored; limits "0 0" taken as none
        return armrl.load_arm(path)


@pytest.fixture(scope="module", params=sorted(ARMS))
def real(request, tmp_path_factory) -> tuple[str, armrl.Arm, Path]:
    name, path = request.param, ARMS[request.param]
    if not path.is_file():
        pytest.skip(f"{path} is not installed")
    arm = _load(path)
    goal = arm.end_effector(np.clip(np.full(arm.n_joints, 0.4), arm.lower, arm.upper))
    folder = tmp_path_factory.mktemp(name)
    scene = folder / "scene.toml"
    table = {
        "name": name,
        "urdf": str(path),
        "sim": {"max_torque": 20.0},
        "goal": {"position": goal.tolist(), "tolerance": 0.05 * arm.reach()[1]},
    }
    scene.write_text(tomli_w.dumps(table))
    return name, arm, scene


def test_the_arm_loads_as_its_package_ships_it(real):
    name, arm, _ = real
    joints, unlimited, normal, gravity = EXPECTED[name]
    assert arm.n_joints == joints and int(arm.continuous.sum()) == unlimited
    np.testing.assert_allclose(np.abs(arm.plane[2]), normal, atol=1e-12)
    np.testing.assert_allclose(arm.model.gravity.linear[:2], gravity, atol=1e-12)


def test_info_train_evaluate_and_view(real, tmp_path, capsys):
    name, arm, scene = real
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["info", "--scene", str(scene)]) == 0
        assert "plane:" in capsys.readouterr().out
        for experiment in ("ahc-pos", "ahc-tor", "q-pos", "q-tor"):
            run = tmp_path / experiment
            argv = ["train", experiment, "--scene", str(scene), "--cycles", "1", "--trials", "3"]
            assert main([*argv, "--out", str(run)]) == 0, capsys.readouterr().err
            summary = json.loads((run / "summary.json").read_text())
            assert summary["cycles"] == 1
        capsys.readouterr()
        assert main(["evaluate", str(tmp_path / "q-pos"), "--trials", "3"]) == 0
        assert "greedy" in capsys.readouterr().out
        page = tmp_path / "replay.html"
        assert main(["view", str(tmp_path / "ahc-tor"), "--trials", "1", "--html", str(page)]) == 0
    assert page.stat().st_size > 10_000


def test_crosscheck_under_gravity(real, capsys):
    name, arm, scene = real
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        code = main(
            ["crosscheck", "--scene", str(scene), "--trajectories", "2", "--seconds", "0.3",
             "--configurations", "30", "--json"]
        )  # fmt: skip
    report = json.loads(capsys.readouterr().out)
    assert report["gravity"] == [0.0, 0.0, -9.81]
    if name == "two_joint_robot":  # link_1's inertia is no rigid body's: the engines part
        assert code == 1 and "mujoco_error" in report["dynamics"]
        assert any("acceleration error vs pybullet" in f for f in report["failures"])
        with pytest.warns(UserWarning, match="link 'link_1'.*triangle inequality"):
            armrl.load_arm(ARMS[name])
    else:
        assert code == 0, report["failures"]


def test_an_arm_without_collision_cylinders_is_drawn_as_its_skeleton():
    """pendulum5 has spheres only: Figure 2 draws it joint to joint and on to the bob."""
    arm = _load(ARMS["pendulum5"])
    q = np.full(5, 0.3)
    segments = arm.segments(q)
    assert segments.shape == (5, 2, 2)
    np.testing.assert_allclose(segments[-1, 1], arm.end_effector(q), atol=1e-12)
    np.testing.assert_allclose(segments[1:, 0], segments[:-1, 1], atol=1e-12)  # a chain
