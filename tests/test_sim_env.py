"""Tests of the batched simulator (:mod:`armrl.sim.batch`) and the Gymnasium environment.

The reinforcement schedule of the paper's section 3 is checked rule by rule on
constructed states, placed with :meth:`armrl.sim.batch.BatchSim.set_state`: the
destination (``0.5 + 0.5 exp(-sum |dtheta|)``, judged on the state at the end of
the control step), collisions with obstacles and joint limits
(``-0.025 |dtheta_i|`` of the joint involved, floored at ``-0.30``), excessive
speed (``-0.05`` without ending the trial), zero otherwise, and truncation after
``sim.max_steps``.  The integration is replayed independently with Pinocchio
(ABA, or CRBA with the nonlinear effects) to check both control modes,
including the PD law of Eq. 7.  Then the environment's Gymnasium contract, its
seeding, its ``info``, and the batch: ``B`` lanes stepped together give
bitwise the same results as ``B`` separate runs.
"""

from __future__ import annotations

import copy
import warnings

import gymnasium
import numpy as np
import pinocchio as pin
import pytest
from gymnasium.utils.env_checker import check_env

import armrl
from armrl.config import read_toml
from armrl.model.scene import DEFAULT_SCENE, data_path, scene_from_table
from armrl.sim import (
    BLOWUP,
    COLLISION,
    EVENT_NAMES,
    GOAL,
    JOINT_LIMIT,
    NONE,
    TIMEOUT,
    BatchSim,
    StartSampler,
    reward,
    sample_starts,
)

URDF = data_path("urdf", "two_link.urdf")
LANE = np.array([0])


def make_scene(obstacles=None, **changes) -> armrl.Scene:
    """The default scene with ``changes`` (``{"sim": {"substeps": 1}}``) and other obstacles."""
    table = copy.deepcopy(read_toml(DEFAULT_SCENE))
    for key, value in changes.items():
        table[key].update(value)
    if obstacles is not None:
        table["obstacles"] = obstacles
    return scene_from_table(table, urdf=URDF)


@pytest.fixture(scope="module")
def scene() -> armrl.Scene:
    return armrl.load_scene()


@pytest.fixture(scope="module")
def free_scene() -> armrl.Scene:
    """The default arm and goal without obstacles."""
    return make_scene(obstacles=[])


@pytest.fixture(scope="module")
def link1_scene() -> armrl.Scene:
    """An obstacle only link 1 can reach (it lies within 0.5 m of the base)."""
    return make_scene(
        obstacles=[
            {"name": "far", "kind": "circle", "center": [-0.7, -0.4], "radius": 0.1},
            {"name": "block", "kind": "circle", "center": [0.3, 0.25], "radius": 0.1},
        ]
    )


def ik(scene: armrl.Scene) -> np.ndarray:
    """Both inverse-kinematics solutions ``(2, 2)`` of the two-link arm's destination."""
    l1 = l2 = 0.5
    x, y = scene.goal - scene.arm.base_xy
    c2 = (x * x + y * y - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    out = []
    for s in (1.0, -1.0):
        t2 = s * np.arccos(c2)
        out.append([np.arctan2(y, x) - np.arctan2(l2 * np.sin(t2), l1 + l2 * np.cos(t2)), t2])
    return np.array(out)


def one_step(scene, q, dq=(0.0, 0.0), action=(0.0, 0.0), mode="torque"):
    sim = BatchSim(scene, batch=1, mode=mode)
    sim.set_state(LANE, np.array([q], float), np.array([dq], float))
    return sim, sim.step(np.array([action], float))


def contact_angle(sim, q_free, q_hit, tol=1e-9) -> np.ndarray:
    """Bisection along the segment from a free to a colliding configuration."""
    lo, hi = 0.0, 1.0
    assert not sim.in_collision(q_free[None])[0] and sim.in_collision(q_hit[None])[0]
    while hi - lo > tol:
        mid = (lo + hi) / 2
        if sim.in_collision((q_free + mid * (q_hit - q_free))[None])[0]:
            hi = mid
        else:
            lo = mid
    return q_free + lo * (q_hit - q_free)


def approach_along_elbow(sim, q_hit) -> tuple[np.ndarray, float]:
    """A free configuration 0.01 rad of the elbow short of contact, and the way to it."""
    arm = sim.arm
    for offset in (0.3, -0.3, 0.6, -0.6, 1.0, -1.0):
        q_free = q_hit + np.array([0.0, offset])
        if (
            (q_free > arm.lower).all()
            and (q_free < arm.upper).all()
            and not sim.in_collision(q_free[None])[0]
        ):
            break
    else:  # pragma: no cover - the hard-coded configurations below all have one
        raise AssertionError("no free configuration along the elbow")
    direction = float(np.sign(q_hit[1] - q_free[1]))
    q_touch = contact_angle(sim, q_free, q_hit)
    return q_touch - np.array([0.0, 0.0137 * direction]), direction


# -- the reward function on hand-made arrays ----------------------------------------------------
def paper_reward(event, dq, joint) -> float:
    """Section 3, written out once more for a single lane."""
    speed = np.abs(dq)
    if event == GOAL:
        return 0.5 + 0.5 * np.exp(-speed.sum())
    if event in (COLLISION, JOINT_LIMIT):
        return max(-0.025 * speed[joint], -0.30)
    if event == BLOWUP:
        return -0.30
    return -0.05 if speed.max() > 10.0 else 0.0


def test_reward_function_on_hand_made_arrays(scene):
    rows = [
        (NONE, (0.0, 0.0), -1, 0.0),
        (NONE, (3.0, -9.99), -1, 0.0),
        (NONE, (10.0, 0.0), -1, 0.0),  # "greater than 10": exactly 10 is fine
        (NONE, (10.001, 0.0), -1, -0.05),
        (NONE, (0.0, -25.0), -1, -0.05),
        (TIMEOUT, (0.0, 11.0), -1, -0.05),
        (TIMEOUT, (1.0, 1.0), -1, 0.0),
        (GOAL, (0.0, 0.0), -1, 1.0),
        (GOAL, (0.3, -0.4), -1, 0.5 + 0.5 * np.exp(-0.7)),
        (GOAL, (12.0, 0.0), -1, 0.5 + 0.5 * np.exp(-12.0)),  # the goal rule wins
        (COLLISION, (2.0, 6.0), 0, -0.05),
        (COLLISION, (2.0, 6.0), 1, -0.15),
        (COLLISION, (-2.0, -6.0), 1, -0.15),
        (COLLISION, (20.0, 1.0), 0, -0.30),  # -0.5, floored
        (COLLISION, (1.0, 11.0), 0, -0.025),  # the speed rule does not apply
        (JOINT_LIMIT, (4.0, 0.0), 0, -0.1),
        (JOINT_LIMIT, (0.0, -13.0), 1, -0.30),  # -0.325, floored
        (BLOWUP, (0.0, 0.0), -1, -0.30),
    ]
    event = np.array([r[0] for r in rows])
    dq = np.array([r[1] for r in rows])
    joint = np.array([r[2] for r in rows])
    got = reward(scene, event, dq, joint)
    want = np.array([r[3] for r in rows])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-15)
    np.testing.assert_allclose(got, [paper_reward(*r[:3]) for r in rows], rtol=0, atol=1e-15)


def test_reward_uses_the_scene_constants():
    scene = make_scene(
        reward={
            "goal": 1.0,
            "goal_slow": 2.0,
            "collision_gain": 0.1,
            "collision_floor": -1.0,
            "speed_limit": 5.0,
            "speed_penalty": -0.2,
        }
    )
    got = reward(
        scene,
        np.array([GOAL, COLLISION, COLLISION, NONE, NONE]),
        np.array([[0.5, 0.5], [3.0, 0.0], [30.0, 0.0], [6.0, 0.0], [4.0, 0.0]]),
        np.array([-1, 0, 0, -1, -1]),
    )
    np.testing.assert_allclose(got, [1.0 + 2.0 * np.exp(-1.0), -0.3, -1.0, -0.2, 0.0])


# -- rule 1: the destination --------------------------------------------------------------------
@pytest.mark.parametrize("which", [0, 1])
@pytest.mark.parametrize("dq", [(0.0, 0.0), (0.3, -0.2), (-0.4, 0.5)])
def test_goal_reached(scene, which, dq):
    q = ik(scene)[which]
    np.testing.assert_allclose(scene.arm.end_effector(q), scene.goal, atol=1e-12)
    sim, res = one_step(scene, q, dq)
    assert res.event[0] == GOAL and res.terminated[0] and not res.truncated[0]
    end = sim.dq[0]
    if dq == (0.0, 0.0):
        np.testing.assert_array_equal(end, 0.0)
        assert res.reward[0] == 1.0
    else:
        assert np.abs(end - dq).max() > 1e-6  # the arm really moved during the step ...
    # ... and the reward is judged on the velocities at the end of it
    assert res.reward[0] == pytest.approx(0.5 + 0.5 * np.exp(-np.abs(end).sum()), abs=1e-15)
    assert (res.hit_joint[0], res.hit_obstacle[0]) == (-1, -1)


def test_goal_is_judged_at_the_end_of_the_step(scene):
    q_goal, tol = ik(scene)[0], scene.config.goal.tolerance
    # moving into the destination during the step
    dq = np.array([0.0, 2.4])  # 0.12 rad of the elbow: 6 cm of the tip
    q = q_goal - dq * scene.control_period
    assert np.linalg.norm(scene.arm.end_effector(q) - scene.goal) > tol
    sim, res = one_step(scene, q, dq)
    assert np.linalg.norm(sim.end_effector()[0] - scene.goal) <= tol
    assert res.event[0] == GOAL
    # ... and out of it
    sim, res = one_step(scene, q_goal, -dq)
    assert np.linalg.norm(sim.end_effector()[0] - scene.goal) > tol
    assert res.event[0] == NONE and not res.terminated[0] and res.reward[0] == 0.0


def test_fast_through_the_goal_still_counts(free_scene):
    """Arriving faster than 10 rad/s: the goal rule applies, not the speed rule."""
    q_goal, tol = ik(free_scene)[1], free_scene.config.goal.tolerance
    # zero-torque motion is time-reversible: run away from the goal, then turn around
    away, _ = one_step(free_scene, q_goal, (0.0, -12.0))
    sim, res = one_step(free_scene, away.q[0], -away.dq[0])
    assert np.linalg.norm(free_scene.arm.end_effector(away.q[0]) - free_scene.goal) > 0.1
    assert np.linalg.norm(sim.end_effector()[0] - free_scene.goal) < tol / 4  # Euler: O(dt)
    assert np.abs(sim.dq[0]).max() > 10
    assert res.event[0] == GOAL and res.terminated[0]
    want = 0.5 + 0.5 * np.exp(-np.abs(sim.dq[0]).sum())
    assert res.reward[0] == pytest.approx(want, abs=1e-15) and res.reward[0] > 0.5


# -- rule 2: collisions with obstacles and joint limits -----------------------------------------
@pytest.mark.parametrize(("speed", "floored"), [(2.0, False), (20.0, True)])
def test_collision_of_link1(link1_scene, speed, floored):
    sim = BatchSim(link1_scene)
    q_hit = contact_angle(sim, np.array([0.0, 0.0]), np.array([0.8, 0.0]))
    q = q_hit - np.array([0.0173, 0.0])
    sim, res = one_step(link1_scene, q, (speed, 0.0))
    assert res.event[0] == COLLISION and res.terminated[0] and not res.truncated[0]
    assert res.hit_joint[0] == 0
    assert link1_scene.obstacles[res.hit_obstacle[0]].name == "block"
    # the state stops at the substep of contact, just past the contact angle
    assert 0 < sim.q[0, 0] - q_hit[0] <= speed * link1_scene.config.sim.dt * 1.05
    assert abs(sim.dq[0, 0]) == pytest.approx(speed, rel=0.05)
    want = max(-0.025 * abs(sim.dq[0, 0]), -0.30)
    assert res.reward[0] == pytest.approx(want, abs=1e-15)
    assert (res.reward[0] == -0.30) == floored


@pytest.mark.parametrize(
    ("obstacle", "q_hit"),
    [
        ("post", (-1.08155579, -0.38656389)),
        ("wall", (-2.02740459, -1.05834621)),
        ("pillar", (1.67243819, 0.30237976)),
    ],
)
def test_collision_of_link2_with_each_obstacle(scene, obstacle, q_hit):
    """Link 2 reaches every obstacle of the default scene; the reward uses |dtheta_2|."""
    q, direction = approach_along_elbow(BatchSim(scene), np.array(q_hit))
    dq = np.array([0.5, 6.0 * direction])
    sim, res = one_step(scene, q, dq)
    assert res.event[0] == COLLISION and res.terminated[0]
    assert res.hit_joint[0] == 1
    assert scene.obstacles[res.hit_obstacle[0]].name == obstacle
    want = -0.025 * abs(sim.dq[0, 1])
    assert res.reward[0] == pytest.approx(want, abs=1e-15)
    assert want != pytest.approx(-0.025 * abs(sim.dq[0, 0]))


@pytest.mark.parametrize(
    ("joint", "side", "speed"),
    [
        (0, +1, 2.0),
        (0, -1, 3.0),
        (1, +1, 4.0),
        (1, -1, 15.0),
    ],
)
def test_joint_limit_hit(free_scene, joint, side, speed):
    arm = free_scene.arm
    q = np.array([0.3, 0.3])
    q[joint] = (arm.upper if side > 0 else arm.lower)[joint] - side * 0.01
    dq = np.zeros(2)
    dq[joint] = side * speed
    sim, res = one_step(free_scene, q, dq)
    assert res.event[0] == JOINT_LIMIT and res.terminated[0] and not res.truncated[0]
    assert res.hit_joint[0] == joint and res.hit_obstacle[0] == -1
    beyond = sim.q[0, joint] - (arm.upper if side > 0 else arm.lower)[joint]
    assert 0 < side * beyond <= speed * free_scene.config.sim.dt * 1.2
    want = max(-0.025 * abs(sim.dq[0, joint]), -0.30)
    assert res.reward[0] == pytest.approx(want, abs=1e-15)
    assert (want == -0.30) == (speed > 12)


def test_joint_limit_in_the_default_scene(scene):
    q = np.array([scene.arm.upper[0] - 0.01, 0.0])
    assert not BatchSim(scene).in_collision(np.array([q, q + [0.01 - 1e-9, 0.0]])).any()
    sim, res = one_step(scene, q, (1.0, 0.0))
    assert res.event[0] == JOINT_LIMIT and res.hit_joint[0] == 0
    assert res.reward[0] == pytest.approx(-0.025 * abs(sim.dq[0, 0]))


def test_blowup(free_scene):
    sim, res = one_step(free_scene, (0.0, 0.5), (150.0, 0.0))
    assert res.event[0] == BLOWUP and res.terminated[0]
    assert res.reward[0] == -0.30
    assert np.isfinite(sim.q).all() and (sim.dq == 0).all()


# -- rule 3 and the rest: speed, zero, truncation -----------------------------------------------
@pytest.mark.parametrize("dq", [(0.0, 16.0), (0.0, -16.0), (14.0, -14.0), (-12.0, 0.0)])
def test_speed_penalty_without_termination(free_scene, dq):
    sim, res = one_step(free_scene, (0.0, 0.0) if dq[0] == 0 else (-1.0, 0.0), dq)
    assert np.abs(sim.dq[0]).max() > 10
    assert res.event[0] == NONE and not res.terminated[0] and not res.truncated[0]
    assert res.reward[0] == -0.05


def test_speed_penalty_in_the_default_scene(scene):
    q = np.array([-0.5, 1.2])
    sim, res = one_step(scene, q, (0.0, 16.0))
    assert not BatchSim(scene).in_collision(np.linspace(q, sim.q[0], 20)).any()
    assert np.abs(sim.dq[0]).max() > 10
    assert (res.event[0], res.reward[0], res.terminated[0]) == (NONE, -0.05, False)


def test_moderate_speed_gives_zero(free_scene):
    sim, res = one_step(free_scene, (0.0, 0.0), (0.0, 8.0))
    assert 0 < np.abs(sim.dq[0]).max() < 10
    assert (res.event[0], res.reward[0], res.terminated[0], res.truncated[0]) == (
        NONE,
        0.0,
        False,
        False,
    )


def test_truncation_after_max_steps(scene):
    sim = BatchSim(scene)
    q = np.array([[-1.0, 1.0]])
    assert not sim.in_collision(q)[0]
    sim.set_state(LANE, q)
    max_steps = scene.config.sim.max_steps
    assert max_steps == 100
    for t in range(1, max_steps + 1):
        res = sim.step(np.zeros((1, 2)))
        assert sim.steps[0] == t and res.reward[0] == 0.0 and not res.terminated[0]
        if t < max_steps:
            assert res.event[0] == NONE and not res.truncated[0]
    assert res.event[0] == TIMEOUT and res.truncated[0]
    np.testing.assert_array_equal(sim.q, q)  # at rest with no torque nothing moved
    # placing the lane again restarts its counter
    sim.set_state(LANE, q)
    assert sim.steps[0] == 0
    assert not sim.step(np.zeros((1, 2))).truncated[0]


def test_truncation_counts_per_lane():
    scene = make_scene(obstacles=[], sim={"max_steps": 3})
    sim = BatchSim(scene, batch=2)
    sim.set_state(np.array([0, 1]), np.array([[0.0, 1.0], [1.0, 1.0]]))
    sim.step(np.zeros((2, 2)))
    sim.set_state(np.array([1]), np.array([[1.0, 1.0]]))
    truncated = [sim.step(np.zeros((2, 2))).truncated.tolist() for _ in range(3)]
    assert truncated == [[False, False], [True, False], [True, True]]


@pytest.mark.parametrize("backend", ["numba", "pinocchio"])
def test_end_q_keeps_the_state_each_trial_ended_in(backend):
    """Lanes end at different steps; ``end_q`` holds each one's final angles, also after
    the lane is placed at a new start, and no other lane's."""
    scene = make_scene(obstacles=[], sim={"max_steps": 3})
    sim = BatchSim(scene, batch=2, mode="torque", backend=backend)
    sim.set_state(np.array([0, 1]), np.array([[0.0, 1.0], [1.0, 1.0]]))
    torque = np.array([[2.0, -1.0], [0.5, 0.5]])
    sim.step(torque)
    sim.set_state(np.array([1]), np.array([[1.0, 1.0]]))  # lane 1 is a step behind
    for t in range(3):
        before = sim.end_q.copy()
        ended = sim.step(torque).truncated
        assert ended.tolist() == [t == 1, t == 2]
        np.testing.assert_array_equal(sim.end_q[ended], sim.q[ended])
        np.testing.assert_array_equal(sim.end_q[~ended], before[~ended])
        final = sim.end_q.copy()
        sim.set_state(np.flatnonzero(ended), np.zeros((int(ended.sum()), 2)))
        np.testing.assert_array_equal(sim.end_q, final)
    assert not np.array_equal(sim.end_q[0], sim.end_q[1])


# -- the dynamics, replayed independently -------------------------------------------------------
def crba_ddq(arm, q, dq, tau) -> np.ndarray:
    """Joint accelerations by CRBA and RNEA (not ABA): ``M^-1 (tau - h)``."""
    model, data = arm.model, arm.model.createData()
    mass = pin.crba(model, data, q)
    mass = np.triu(mass) + np.triu(mass, 1).T
    return np.linalg.solve(mass, tau - pin.nonLinearEffects(model, data, q, dq))


def test_position_mode_zero_action_from_rest(scene):
    sim = BatchSim(scene, batch=3, mode="position")
    q = np.array([[-1.0, 1.0], [0.2, -0.4], [2.0, 0.1]])
    assert not sim.in_collision(q).any()
    sim.set_state(np.arange(3), q)
    for _ in range(5):
        res = sim.step(np.zeros((3, 2)))
    np.testing.assert_array_equal(sim.q, q)
    np.testing.assert_array_equal(sim.dq, 0.0)
    assert (res.event == NONE).all() and (res.reward == 0).all()


@pytest.mark.parametrize(
    ("q", "dq", "action"),
    [
        ((0.3, -0.7), (0.0, 0.0), (0.1, -0.05)),
        ((-1.0, 1.0), (1.5, -2.0), (0.2, 0.3)),
        ((0.5, 0.5), (-3.0, 1.0), (0.0, 0.0)),
    ],
)
def test_position_mode_first_substep_is_eq7(q, dq, action):
    """With one substep per control step the torque is exactly ``k1 dtheta - k2 dtheta_dot``."""
    scene = make_scene(obstacles=[], sim={"substeps": 1})
    dt, k1, k2 = scene.config.sim.dt, scene.config.pd.k1, scene.config.pd.k2
    assert (k1, k2) == (100.0, 3.0)
    q, dq, action = (np.array(v, float) for v in (q, dq, action))
    tau = k1 * action - k2 * dq
    assert (np.abs(tau) < scene.arm.effort).all()
    sim, res = one_step(scene, q, dq, action, mode="position")
    ddq = (sim.dq[0] - dq) / dt
    np.testing.assert_allclose(ddq, crba_ddq(scene.arm, q, dq, tau), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(sim.q[0], q + dt * sim.dq[0], rtol=0, atol=1e-15)
    assert res.event[0] == NONE


def test_position_mode_torque_saturates():
    scene = make_scene(obstacles=[], sim={"substeps": 1})
    q, dq, action = np.array([0.0, 1.0]), np.array([-2.0, 2.0]), np.array([1.0, -1.0])
    effort = scene.arm.effort
    assert (np.abs(100.0 * action - 3.0 * dq) > effort).all()  # 106 Nm > 100 Nm
    sim, _ = one_step(scene, q, dq, action, mode="position")
    ddq = (sim.dq[0] - dq) / scene.config.sim.dt
    np.testing.assert_allclose(
        ddq, crba_ddq(scene.arm, q, dq, effort * np.sign(action)), rtol=1e-9, atol=1e-9
    )


@pytest.mark.parametrize("mode", ["torque", "position"])
def test_control_step_replayed_with_pinocchio(free_scene, mode):
    """A full control step: ``substeps`` semi-implicit Euler steps, the PD set point held."""
    cfg = free_scene.config
    q0, dq0 = np.array([0.4, -1.1]), np.array([0.7, -0.3])
    action = np.array([0.15, -0.1]) if mode == "position" else np.array([3.0, -2.0])
    sim, res = one_step(free_scene, q0, dq0, action, mode=mode)
    model, data = free_scene.arm.model, free_scene.arm.model.createData()
    q, dq = q0.copy(), dq0.copy()
    for _ in range(cfg.sim.substeps):
        if mode == "position":
            tau = cfg.pd.k1 * (q0 + action - q) - cfg.pd.k2 * dq
        else:
            tau = action
        dq = dq + cfg.sim.dt * pin.aba(model, data, q, dq, tau)
        q = q + cfg.sim.dt * dq
    np.testing.assert_allclose(sim.q[0], q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(sim.dq[0], dq, rtol=0, atol=1e-12)
    assert res.event[0] == NONE


@pytest.mark.parametrize("mode", ["torque", "position"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_actions_raise(free_scene, mode, bad):
    sim = BatchSim(free_scene, batch=2, mode=mode)
    sim.set_state(np.arange(2), np.array([[0.0, 1.0], [1.0, 1.0]]))
    q, dq = sim.q.copy(), sim.dq.copy()
    with pytest.raises(ValueError, match="NaN or infinity"):
        sim.step(np.array([[0.0, 0.0], [bad, 0.0]]))
    np.testing.assert_array_equal(sim.q, q)  # nothing happened
    np.testing.assert_array_equal(sim.dq, dq)
    env = armrl.ArmEnv(free_scene, control=mode)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN or infinity"):
        env.step(np.array([bad, 0.0]))


def test_wrong_action_shape_raises(free_scene):
    sim = BatchSim(free_scene, batch=2)
    with pytest.raises(ValueError, match="shape"):
        sim.step(np.zeros((1, 2)))
    with pytest.raises(ValueError):
        BatchSim(free_scene, mode="velocity")
    with pytest.raises(ValueError):
        BatchSim(free_scene, batch=0)


@pytest.mark.parametrize(
    ("mode", "big", "bound"),
    [
        ("torque", (500.0, -1e9), (100.0, -100.0)),
        ("position", (3.0, -50.0), (1.0, -1.0)),
    ],
)
def test_actions_beyond_the_bound_are_clipped(free_scene, mode, big, bound):
    # one substep: 100 Nm for a whole control period would exceed sim.max_speed (a blow-up)
    scene = make_scene(obstacles=[], sim={"substeps": 1})
    sims = []
    for action in (big, bound):
        sim, res = one_step(scene, (0.0, 0.5), (0.0, 0.0), action, mode=mode)
        assert res.event[0] == NONE
        sims.append((sim.q.copy(), sim.dq.copy(), res.event[0]))
    np.testing.assert_array_equal(sims[0][0], sims[1][0])
    np.testing.assert_array_equal(sims[0][1], sims[1][1])
    # and the bound really acts: a smaller action gives a different state
    sim, _ = one_step(scene, (0.0, 0.5), (0.0, 0.0), np.array(bound) * 0.5, mode=mode)
    assert not np.array_equal(sim.dq, sims[1][1])
    # the environment's normalised action of 1 is the bound with the whole effort range
    env = armrl.ArmEnv(free_scene, control=mode, max_torque=np.inf)
    np.testing.assert_array_equal(env.action_space.high, 1.0)
    np.testing.assert_array_equal(env.action_scale, np.abs(bound))


# -- the environment ----------------------------------------------------------------------------
@pytest.mark.parametrize("control", ["torque", "position"])
def test_check_env(control):
    env = armrl.ArmEnv(control=control)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a warning of the checker is a failure here
        check_env(env, skip_render_check=True)


def test_gymnasium_make():
    env = gymnasium.make("armrl/TwoLinkReach-v0", control="position")
    assert isinstance(env.unwrapped, armrl.ArmEnv)
    assert env.unwrapped.control == "position" and env.unwrapped.sim.mode == "position"
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    obs, r, terminated, truncated, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs) and isinstance(r, float)
    assert gymnasium.make("armrl/TwoLinkReach-v0").unwrapped.control == "torque"
    env.close()


def run_env(env, seed, actions):
    obs, info = env.reset(seed=seed)
    trace = [obs]
    for a in actions:
        obs, r, terminated, truncated, info = env.step(a)
        trace.append(np.append(obs, [r, terminated, truncated]))
        if terminated or truncated:
            trace.append(env.reset()[0])
    return trace


@pytest.mark.parametrize("control", ["torque", "position"])
def test_seeded_resets_are_reproducible(control):
    bound = 10.0 if control == "torque" else 0.4
    actions = np.random.default_rng(0).uniform(-bound, bound, size=(120, 2))
    a = run_env(armrl.ArmEnv(control=control), 123, actions)
    b = run_env(armrl.ArmEnv(control=control), 123, actions)
    assert len(a) == len(b) and len(a) > 121  # at least one trial ended and restarted
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    c = armrl.ArmEnv(control=control).reset(seed=124)[0]
    assert not np.array_equal(a[0], c)
    # the same environment, reseeded, repeats itself too
    env = armrl.ArmEnv(control=control)
    first = env.reset(seed=7)[0]
    env.reset()
    np.testing.assert_array_equal(env.reset(seed=7)[0], first)


def test_reset_is_free_at_rest_within_limits(scene):
    env = armrl.ArmEnv(scene)
    arm, margin = scene.arm, scene.config.sim.start_margin
    starts = []
    for seed in range(40):
        obs, info = env.reset(seed=seed)
        q, dq = obs[0::2], obs[1::2]
        np.testing.assert_array_equal(dq, 0.0)
        assert ((q >= arm.lower + margin) & (q <= arm.upper - margin)).all()
        assert not env.sim.in_collision(q[None])[0]
        assert np.linalg.norm(arm.end_effector(q) - scene.goal) > 2 * scene.config.goal.tolerance
        assert info["event"] is None and info["hit"] is None and info["steps"] == 0
        starts.append(q)
    assert len({tuple(s) for s in starts}) == 40
    # the starts cover the joint space, not a corner of it
    starts = np.array(starts)
    assert (starts.min(axis=0) < arm.lower + 1.5).all() and (
        starts.max(axis=0) > arm.upper - 1.5
    ).all()


def test_reset_from_given_angles(scene):
    env = armrl.ArmEnv(scene)
    obs, _ = env.reset(options={"q": [0.25, -0.5]})
    np.testing.assert_array_equal(obs, [0.25, 0.0, -0.5, 0.0])


def test_observation_layout(free_scene):
    env = armrl.ArmEnv(free_scene)
    env.reset(options={"q": [0.3, -0.2]})
    env.sim.set_state(LANE, np.array([[0.3, -0.2]]), np.array([[1.0, -2.0]]))
    obs, *_ = env.step(np.array([5.0, -5.0]))
    q, dq = env.sim.q[0], env.sim.dq[0]
    np.testing.assert_array_equal(obs, [q[0], dq[0], q[1], dq[1]])  # [θ1, θ̇1, θ2, θ̇2]
    assert dq[0] > 0 > dq[1] and q[0] > 0.3 and q[1] < -0.2
    assert env.observation_space.shape == (4,)
    np.testing.assert_array_equal(env.observation_space.low[0::2], free_scene.arm.lower)
    np.testing.assert_array_equal(env.observation_space.high[1::2], free_scene.config.sim.max_speed)


def test_info_on_collision_limit_goal_and_timeout(scene):
    env = armrl.ArmEnv(scene)
    arm = scene.arm
    # a collision of link 2 with the post
    sim = env.sim
    q, direction = approach_along_elbow(sim, np.array([-1.08155579, -0.38656389]))
    env.reset(options={"q": q})
    sim.set_state(LANE, q[None], np.array([[0.0, 3.0 * direction]]))
    obs, r, terminated, truncated, info = env.step(np.zeros(2))
    assert (info["event"], info["hit"], terminated, truncated) == ("collision", "post", True, False)
    assert r == pytest.approx(-0.025 * abs(sim.dq[0, 1]))
    np.testing.assert_allclose(info["end_effector"], arm.end_effector(sim.q[0]), atol=1e-15)
    assert env.observation_space.contains(obs)
    # a joint limit
    env.reset(options={"q": [0.0, arm.lower[1] + 0.01]})
    sim.set_state(LANE, np.array([[0.0, arm.lower[1] + 0.01]]), np.array([[0.0, -2.0]]))
    obs, r, terminated, truncated, info = env.step(np.zeros(2))
    assert (info["event"], info["hit"], terminated) == ("joint_limit", "joint2", True)
    assert env.observation_space.contains(obs)  # stopped a hair beyond it, clipped
    # the destination
    obs, _ = env.reset(options={"q": ik(scene)[0]})
    obs, r, terminated, truncated, info = env.step(np.zeros(2))
    assert (info["event"], info["hit"], r, terminated) == ("goal", None, 1.0, True)
    np.testing.assert_allclose(info["end_effector"], scene.goal, atol=1e-12)
    # a timeout
    env.reset(options={"q": [-1.0, 1.0]})
    for _ in range(scene.config.sim.max_steps):
        obs, r, terminated, truncated, info = env.step(np.zeros(2))
    assert (info["event"], info["hit"], terminated, truncated) == ("timeout", None, False, True)
    assert info["steps"] == 100
    assert set(info) == {"event", "hit", "end_effector", "steps"}
    assert set(EVENT_NAMES) - {None} == {"goal", "collision", "joint_limit", "timeout", "blowup"}


# -- the batch ----------------------------------------------------------------------------------
def run_lanes(scene, mode, starts, actions, threads=1):
    """Step a batch of ``len(starts)`` lanes; a lane that ends restarts at its next start."""
    batch, steps = starts.shape[0], actions.shape[0]
    sim = BatchSim(scene, batch=batch, mode=mode, threads=threads)
    nxt = np.zeros(batch, dtype=int)
    sim.set_state(np.arange(batch), starts[:, 0])
    out = []
    for t in range(steps):
        res = sim.step(actions[t])
        out.append(
            np.concatenate(
                [
                    sim.q,
                    sim.dq,
                    np.stack(
                        [res.reward, res.event, res.hit_joint, res.hit_obstacle, res.truncated],
                        axis=1,
                    ),
                ],
                axis=1,
            )
        )
        done = np.flatnonzero(res.terminated | res.truncated)
        nxt[done] += 1
        if done.size:
            sim.set_state(done, starts[done, nxt[done]])
    return np.array(out)  # (steps, batch, 9)


@pytest.mark.parametrize(("mode", "threads"), [("torque", 1), ("position", 1), ("torque", 3)])
def test_batch_lanes_equal_separate_runs(scene, mode, threads):
    """Bitwise: a lane's trajectory does not depend on the other lanes (or on threads)."""
    batch, steps = 6, 80
    rng = np.random.default_rng(42)
    sim = BatchSim(scene)
    starts = sample_starts(sim, rng, batch * 40).reshape(batch, 40, 2)
    bound = 20.0 if mode == "torque" else 0.6
    actions = rng.uniform(-bound, bound, size=(steps, batch, 2))
    together = run_lanes(scene, mode, starts, actions, threads=threads)
    events = together[..., 5]
    assert (events == COLLISION).sum() >= 3 and (events == NONE).sum() > 100  # varied lanes
    for lane in range(batch):
        alone = run_lanes(scene, mode, starts[lane : lane + 1], actions[:, lane : lane + 1])
        np.testing.assert_array_equal(together[:, lane], alone[:, 0])


def test_start_sampler_lanes_are_independent(scene):
    batch, block = 4, 5
    sim = BatchSim(scene, batch=batch)
    sampler = StartSampler(sim, [np.random.default_rng(10 + i) for i in range(batch)], block=block)
    pattern = np.random.default_rng(0).random((30, batch)) < 0.5
    pattern[0] = True
    got = [[] for _ in range(batch)]
    for row in pattern:
        lanes = np.flatnonzero(row)
        if lanes.size:
            sampler.reset(lanes)
            for lane in lanes:
                got[lane].append(sim.q[lane].copy())
                assert sim.steps[lane] == 0 and (sim.dq[lane] == 0).all()
    for lane in range(batch):
        solo_sim = BatchSim(scene, batch=1)
        solo = StartSampler(solo_sim, [np.random.default_rng(10 + lane)], block=block)
        want = []
        for _ in range(len(got[lane])):
            solo.reset(np.array([0]))
            want.append(solo_sim.q[0].copy())
        assert len(want) > block  # the buffer was refilled at least once
        np.testing.assert_array_equal(got[lane], want)
        # and every start is a valid one
        assert not sim.in_collision(np.array(want)).any()
    # different generators give different starts
    assert not np.array_equal(got[0][0], got[1][0])


def test_start_sampler_state_round_trip(scene):
    sim = BatchSim(scene, batch=2)
    sampler = StartSampler(sim, [np.random.default_rng(1), np.random.default_rng(2)], block=3)
    sampler.reset(np.arange(2))
    saved = sampler.state()
    sampler.reset(np.arange(2))
    after = sim.q.copy()
    sampler.load_state(saved)
    sampler.reset(np.arange(2))
    np.testing.assert_array_equal(sim.q, after)
    with pytest.raises(ValueError):
        StartSampler(sim, [np.random.default_rng(1)])


def test_env_reports_a_dynamics_blowup_in_info():
    """Past the hard speed bound the trial ends as a failure flagged ``blowup``, without NaN."""
    scene = make_scene(obstacles=[], sim={"max_speed": 1.0})
    env = armrl.ArmEnv(scene, control="torque", max_torque=np.inf)
    env.reset(options={"q": [0.0, 0.5]})
    obs, r, terminated, truncated, info = env.step(np.ones(2))  # full torque
    assert (info["event"], info["hit"], terminated, truncated) == ("blowup", None, True, False)
    assert r == scene.config.reward.collision_floor
    assert np.isfinite(obs).all() and env.observation_space.contains(obs)
    assert (env.sim.dq == 0).all()
