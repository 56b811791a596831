"""Joints without limits (issue 14): ``continuous`` joints, and revolute ones whose limits
give no range, load with one coordinate each, have no joint-limit events, and keep their
angles in ``[-pi, pi)`` on both backends, with Eq. 7's error taken the short way round."""

from __future__ import annotations

import re
import warnings

import numpy as np
import pinocchio as pin
import pytest

import armrl
from armrl.model.scene import scene_from_table
from armrl.sim import BatchSim
from armrl.sim.events import JOINT_LIMIT
from armrl.sim.laws import pd_torque, wrap_angle

from chains import chain_urdf

LIMIT2 = re.compile(r'(<joint name="joint2" type=")revolute(">.*?)<limit [^>]*/>', re.S)


def wrist_urdf(tmp_path, kind: str = "continuous"):
    """A two-link arm whose second joint has no limits: ``continuous`` (no ``<limit>``), or
    revolute with ``lower == upper == 0`` as exporters write it (``"zero-range"``)."""
    text = chain_urdf([0.5, 0.4], [0.5, 0.5], lower=-50.0, upper=50.0)  # joint1 never stops
    if kind == "continuous":
        text, count = LIMIT2.subn(r"\1continuous\2", text)
    else:
        text, count = LIMIT2.subn(
            r'\1revolute\2<limit lower="0" upper="0" effort="50" velocity="20"/>', text
        )
    assert count == 1
    path = tmp_path / f"{kind}.urdf"
    path.write_text(text)
    return path


@pytest.mark.parametrize("kind", ["continuous", "zero-range"])
def test_a_joint_without_limits_loads_with_one_coordinate(tmp_path, kind):
    path = wrist_urdf(tmp_path, kind)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        arm = armrl.load_arm(path)
    assert any("give no range" in str(w.message) for w in caught) == (kind == "zero-range")
    assert arm.model.nq == arm.model.nv == 2
    assert arm.continuous.tolist() == [False, True]
    assert arm.lower[1] == -np.pi and arm.upper[1] == np.pi
    # the same dynamics as Pinocchio's own continuous joint (cos, sin coordinates)
    if kind == "continuous":
        raw = pin.buildModelFromUrdf(str(path))
        assert raw.nq == 3  # joint2 as (cos, sin)
        raw.gravity.linear = arm.gravity
        rng = np.random.default_rng(0)
        for _ in range(10):
            q, dq, tau = rng.uniform(-3, 3, 2), rng.uniform(-2, 2, 2), rng.uniform(-1, 1, 2)
            q_raw = np.array([q[0], np.cos(q[1]), np.sin(q[1])])
            ref = pin.aba(raw, raw.createData(), q_raw, dq, tau)
            np.testing.assert_allclose(arm.forward_dynamics(q, dq, tau), ref, atol=1e-10)


def test_wrap_angle_and_the_short_way_round():
    for x in (-7.0, -np.pi, -1.0, 0.0, 3.0, np.pi, 10.0):
        w = wrap_angle(x)
        assert -np.pi <= w < np.pi and np.isclose(np.cos(w), np.cos(x))
    # just past pi the error to a target just below pi is small, not 2 pi
    assert pd_torque(10.0, 0.0, np.pi - 0.1, -np.pi + 0.1, 0.0, 100.0, True) == pytest.approx(-2.0)
    assert pd_torque(10.0, 0.0, np.pi - 0.1, -np.pi + 0.1, 0.0, 100.0, False) > 60


@pytest.mark.parametrize("mode", ["torque", "position"])
def test_a_spinning_wrist_wraps_and_never_hits_a_limit_on_both_backends(tmp_path, mode):
    path = wrist_urdf(tmp_path)
    table = {"urdf": str(path), "goal": {"position": [0.9, 0.0], "tolerance": 0.01},
             "sim": {"gravity": [0.0, 0.0, 0.0], "max_steps": 1000, "max_torque": 5.0}}  # fmt: skip
    scene = scene_from_table(table, tmp_path / "scene.toml")
    action = np.array([[0.0, 2.0]]) if mode == "torque" else np.array([[0.0, 0.8]])
    runs = []
    for backend in ("numba", "pinocchio"):
        sim = BatchSim(scene, 1, mode, backend=backend)
        sim.set_state(np.arange(1), np.array([[0.0, 3.0]]))
        seen = []
        for _ in range(40):
            result = sim.step(action)
            assert result.event[0] != JOINT_LIMIT
            seen.append(sim.q[0, 1])
        seen = np.array(seen)
        assert (seen >= -np.pi).all() and (seen < np.pi).all()
        assert (np.diff(seen) < -np.pi).any()  # it went round past pi, and was wrapped
        runs.append(np.concatenate([sim.q[0], sim.dq[0]]))
    np.testing.assert_allclose(runs[0], runs[1], atol=1e-9)


def test_the_tile_coding_of_a_joint_without_limits_wraps_around(tmp_path):
    """Angles just either side of +-pi share cells in every tiling, as angles just either
    side of 0 share most: the CMAC sees the joint's circle, not a segment cut at pi."""
    from armrl.learn.agents import make_agent
    from armrl.train.presets import preset

    arm = armrl.load_arm(wrist_urdf(tmp_path))
    agent = make_agent(preset("q-pos").agent, arm.lower, arm.upper, np.arange(1), arm.continuous)
    coder = agent.coder
    assert coder.periodic.tolist() == [False, False, True, False]
    eps = 1e-3
    below, above = np.array([[0.3, 0.0, np.pi - eps, 0.0]]), np.array([[0.3, 0.0, -np.pi, 0.0]])
    near = np.array([[0.3, 0.0, eps, 0.0]]), np.array([[0.3, 0.0, -eps, 0.0]])
    across_pi = (coder.indices(below) == coder.indices(above)).mean()
    across_zero = (coder.indices(near[0]) == coder.indices(near[1])).mean()
    assert across_pi >= across_zero > 0.5
    # the limited joint keeps its edge cells: its two ends share nothing
    ends = np.array([[arm.lower[0], 0.0, 0.0, 0.0]]), np.array([[arm.upper[0], 0.0, 0.0, 0.0]])
    assert not (coder.indices(ends[0]) == coder.indices(ends[1])).any()
    # a Trainer builds its agent so
    from armrl.model.scene import scene_from_table
    from armrl.train.trainer import Trainer

    table = {"urdf": str(wrist_urdf(tmp_path)), "goal": {"position": [0.9, 0.0]},
             "sim": {"max_torque": 5.0}}  # fmt: skip
    scene = scene_from_table(table, tmp_path / "scene.toml")
    trainer = Trainer(preset("q-pos", trials=2, cycles=1), scene=scene)
    assert trainer.agent.coder.periodic.tolist() == [False, False, True, False]


def test_wrapping_never_leaves_the_range_and_starts_cover_the_circle(tmp_path):
    from armrl.sim import sample_starts

    assert wrap_angle(np.nextafter(np.pi, 0.0)) >= -np.pi  # rounding: clamped, no limit hit
    table = {"urdf": str(wrist_urdf(tmp_path)), "goal": {"position": [0.9, 0.0]},
             "sim": {"max_torque": 5.0}}  # fmt: skip
    scene = scene_from_table(table, tmp_path / "scene.toml")
    q = sample_starts(BatchSim(scene, 1), np.random.default_rng(0), 4000)
    margin = scene.config.sim.start_margin
    assert np.abs(q[:, 1]).max() > np.pi - margin / 4  # the wrist: the whole circle
    assert np.abs(q[:, 0]).max() <= 50.0 - margin  # the limited joint keeps its margin
