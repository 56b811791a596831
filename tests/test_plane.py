"""Arms in any plane (issue 14): parallel joint axes along any direction, the scene in the
plane's own 2-D coordinates, and world gravity acting on an arm in a vertical plane.

Each arm here is a file as a user would hand it over, with its axes along world x, -y or
a tilted direction; armrl re-expresses it in its plane frame (:mod:`armrl.model.plane`).
The checks compare against Pinocchio run on the file itself, in the world frame: the
same joint coordinates must give the same dynamics under the same world gravity, and
the same tip, turned into the plane.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import armrl
from armrl.errors import URDFError
from armrl.model.plane import plane_of
from armrl.model.scene import scene_from_table
from armrl.sim import BatchSim
from armrl.sim.planar import PlanarModel
from armrl.tools.crosscheck import run_crosscheck

from chains import chain_urdf

G = np.array([0.0, 0.0, -9.81])
# the arm's base turned by these rpy: axes along +x (a vertical y-z plane), along -y (a
# vertical x-z plane), and tilted 30 degrees off vertical
MOUNTS = {
    "x": (0.0, math.pi / 2, 0.0),
    "minus_y": (math.pi / 2, 0.0, 0.0),
    "tilted": (math.pi / 3, 0.0, 0.4),
}


def mounted(folder: Path, name: str, n: int = 2, rpy=None) -> Path:
    """A chain of ``n`` links hung from a ``world`` link by a fixed joint turned by ``rpy``."""
    rpy = MOUNTS[name] if rpy is None else rpy
    text = chain_urdf([0.5] * n, [0.5] * n, com=[(0.22, 0.01, 0.0)] * n)
    mount = (
        '<link name="world"/><joint name="mount" type="fixed"><parent link="world"/>'
        f'<child link="base"/><origin xyz="0.1 -0.2 0.3" rpy="{" ".join(map(repr, rpy))}"/>'
        "</joint>"
    )
    text = text.replace('<link name="base"', mount + '<link name="base"', 1)
    path = folder / f"{name}{n}.urdf"
    path.write_text(text)
    return path


def raw_model(path: Path) -> tuple[pin.Model, pin.Data]:
    """Pinocchio's model of the file as written, in the world frame, under world gravity."""
    model = pin.buildModelFromUrdf(str(path))
    model.gravity.linear = G
    return model, model.createData()


@pytest.mark.parametrize("name", sorted(MOUNTS))
def test_plane_frame_keeps_the_dynamics_and_turns_the_kinematics(tmp_path, name):
    path = mounted(tmp_path, name, n=3)
    arm = armrl.load_arm(path)  # world gravity -z by default
    model, data = raw_model(path)
    axis = np.asarray(pin.computeJointJacobians(model, data, pin.neutral(model)))[3:, 0]
    np.testing.assert_allclose(arm.plane[2], axis, atol=1e-12)  # the plane's normal
    np.testing.assert_allclose(arm.plane @ arm.plane.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(arm.plane) == pytest.approx(1.0)
    rng = np.random.default_rng(3)
    planar = PlanarModel.from_arm(arm)
    for _ in range(20):
        q, dq, tau = rng.uniform(-2, 2, 3), rng.uniform(-3, 3, 3), rng.uniform(-2, 2, 3)
        ref = pin.aba(model, data, q, dq, tau)
        np.testing.assert_allclose(arm.forward_dynamics(q, dq, tau), ref, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(planar.aba(q, dq, tau), ref, rtol=1e-9, atol=1e-9)
        pin.framesForwardKinematics(model, data, q)
        tip = data.oMf[model.getFrameId("tip")].translation
        np.testing.assert_allclose(arm.end_effector(q), (arm.plane @ tip)[:2], atol=1e-12)


def test_a_vertical_arm_falls_and_a_horizontal_one_does_not(tmp_path):
    vertical = armrl.load_arm(mounted(tmp_path, "x"))
    at_rest = np.zeros(2)
    ddq = vertical.forward_dynamics(at_rest, at_rest, at_rest)
    assert np.abs(ddq).max() > 1.0  # stretched out sideways, it swings down
    # in the plane frame, gravity is "down": y is up
    np.testing.assert_allclose(vertical.model.gravity.linear, [0.0, -9.81, 0.0], atol=1e-12)
    flat = armrl.load_arm("two_link")
    np.testing.assert_array_equal(flat.plane, np.eye(3))
    assert (flat.forward_dynamics(at_rest, at_rest, at_rest) == 0.0).all()
    assert not PlanarModel.from_arm(flat).gravity.any()


def test_the_planar_backend_matches_pinocchio_under_gravity(tmp_path):
    """The compiled backend steps a vertical arm as the Pinocchio reference does."""
    path = mounted(tmp_path, "minus_y")
    table = {"urdf": str(path), "goal": {"position": [0.4, 0.3]}}
    scene = scene_from_table(table, tmp_path / "scene.toml")
    q0 = np.array([[0.3, -0.5], [1.0, 0.2]])
    runs = []
    for backend in ("numba", "pinocchio"):
        sim = BatchSim(scene, 2, "torque", backend=backend)
        sim.set_state(np.arange(2), q0)
        for _ in range(5):
            sim.step(np.zeros((2, 2)))
        runs.append(np.concatenate([sim.q, sim.dq], axis=1))
    assert np.abs(runs[0][:, 2:]).max() > 0.5  # unpowered, it fell
    np.testing.assert_allclose(runs[0], runs[1], rtol=1e-9, atol=1e-9)


def test_crosscheck_holds_a_vertical_arm_under_gravity_against_pybullet(tmp_path):
    report = run_crosscheck(
        urdf=str(mounted(tmp_path, "x")),
        trajectories=2,
        seconds=0.2,
        configurations=40,
        use_mujoco=False,
    )
    assert not report["failures"], report["failures"]
    assert np.linalg.norm(report["gravity"]) == pytest.approx(9.81)


def test_non_parallel_axes_are_refused_naming_both_joints(tmp_path):
    text = chain_urdf([0.5, 0.5], [0.5, 0.5], axes=["0 0 1", "0 1 0"])
    path = tmp_path / "bent.urdf"
    path.write_text(text)
    with pytest.raises(URDFError, match="joints 'joint1' and 'joint2' turn about axes"):
        armrl.load_arm(path)
    model = pin.buildModelFromUrdf(str(path))
    with pytest.raises(URDFError, match="not parallel"):
        plane_of(model, path)


def test_the_packaged_arm_stood_up_loads_in_its_vertical_plane(tmp_path):
    """The paper's arm with its first joint rolled by pi/2 (it used to be refused as "not
    about z") is the same arm in the vertical x-z plane: the same reach, gravity in-plane."""
    from armrl.model.data import data_path

    text = data_path("urdf", "two_link.urdf").read_text()
    first = '<origin xyz="0.0 0 0" rpy="0 0 0"/>'
    assert text.count(first) == 1
    path = tmp_path / "standing.urdf"
    path.write_text(text.replace(first, '<origin xyz="0.0 0 0" rpy="1.5707963267948966 0 0"/>'))
    standing, flat = armrl.load_arm(path), armrl.load_arm("two_link")
    assert standing.reach() == pytest.approx(flat.reach())
    np.testing.assert_allclose(np.abs(standing.plane[2]), [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(standing.model.gravity.linear, [0.0, -9.81, 0.0], atol=1e-12)
    q = np.array([0.4, -0.7])
    np.testing.assert_allclose(standing.end_effector(q), flat.end_effector(q), atol=1e-12)


def test_a_urdf_without_torque_limits_takes_the_scene_s(tmp_path):
    """``effort="0"`` (as example-robot-data writes it) gives no torque limit: the scene's
    ``sim.max_torque`` does, and without one the scene says which key to set."""
    from armrl.errors import SceneError

    text = chain_urdf([0.5, 0.5], [0.5, 0.5]).replace('effort="50"', 'effort="0"', 1)
    assert 'effort="0"' in text
    path = tmp_path / "no_effort.urdf"
    path.write_text(text)
    assert armrl.load_arm(path).effort[0] == 0.0
    table = {"urdf": str(path), "goal": {"position": [0.4, 0.3]}}
    with pytest.raises(SceneError, match=r"sim.max_torque: required.*\['joint1'\]"):
        scene_from_table(table, tmp_path / "scene.toml")
    scene = scene_from_table({**table, "sim": {"max_torque": 7.5}}, tmp_path / "scene.toml")
    assert scene.arm.effort.tolist() == [7.5, 50.0]
    assert scene.arm.model.effortLimit.tolist() == [7.5, 50.0]
    sim = BatchSim(scene, 1, "torque")
    np.testing.assert_array_equal(sim.check_action(np.full((1, 2), 1e3)), [[7.5, 50.0]])


@pytest.mark.parametrize("name", sorted(MOUNTS))
def test_figure_4_s_inverse_kinematics_reach_the_destination_in_any_plane(tmp_path, name):
    """The IK solutions Figure 4 marks put the tip on the destination, whichever way the
    arm hangs and its links point at q = 0."""
    from armrl.tools.report import ik_solutions

    path = mounted(tmp_path, name)
    arm = armrl.load_arm(path)
    goal = arm.end_effector(np.array([0.7, -1.1]))
    scene = scene_from_table(
        {"urdf": str(path), "goal": {"position": goal.tolist()}}, tmp_path / "s.toml"
    )
    solutions = ik_solutions(scene)
    for q in solutions:
        np.testing.assert_allclose(arm.end_effector(q), goal, atol=1e-9)
    assert np.abs(solutions[0] - solutions[1]).max() > 0.1  # two different branches
    flat = scene_from_table(
        {"urdf": "two_link", "goal": {"position": [0.55, 0.45]}}, tmp_path / "f.toml"
    )
    np.testing.assert_allclose(
        ik_solutions(flat), [[-0.0954, 1.5608], [1.4661, -1.5608]], atol=1e-3
    )
