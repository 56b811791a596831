"""The shipped four- and five-link arms and scenes (docs/scene.md, issue 15).

Each loads by path and by packaged name with its number of joints; its destination is
reached by collision-free configurations within the limits (the exact solution grid of
``armrl.tools.scenemake.solution_set``, checked by Pinocchio's end effector); from a
meaningful share of random collision-free starts the straight joint-space paths to
sampled goal solutions all collide (measured by ``tools/design_scene.py``: 24.0 % of
300 starts for four links, 23.0 % for five, against 35.3 % for three; the bounds here are
loose); and Eq. 7 holds the stretched arm at the scene's time step without chattering.
The scenes pose the paper's task: its destination and its two circles (as three_link).
"""

from __future__ import annotations

import numpy as np
import pytest

from armrl.model.data import data_path
from armrl.model.scene import load_scene
from armrl.sim import BatchSim, sample_starts
from armrl.tools.scenemake import Chain, solution_set

SCENES = {"four_link": 4, "five_link": 5}


def goal_solutions(scene, sim) -> np.ndarray:
    """Collision-free configurations within the limits whose tip is at the destination."""
    chain = Chain.from_arm(scene.arm, 1.0, 1.0)
    q, label = solution_set(chain, np.asarray(scene.goal, float), 20_000)
    q = q[label >= 0]
    return q[~sim.in_collision(q)]


@pytest.mark.parametrize("name", sorted(SCENES))
def test_scene_loads_with_its_joints(name):
    scene = load_scene(data_path("scenes", f"{name}.toml"))
    assert scene.arm.n_joints == SCENES[name]
    assert load_scene(name).arm.n_joints == SCENES[name]
    assert scene.arm.reach()[1] == pytest.approx(1.0)
    three = load_scene("three_link")  # the paper's destination and its two circles
    np.testing.assert_array_equal(scene.goal, load_scene("paper").goal)
    assert [(o.name, tuple(o.center), o.radius) for o in scene.obstacles] == [
        (o.name, tuple(o.center), o.radius) for o in three.obstacles
    ]


@pytest.mark.parametrize("name", sorted(SCENES))
def test_goal_is_reached_by_collision_free_configurations(name):
    scene = load_scene(name)
    sim = BatchSim(scene, batch=1)
    q = goal_solutions(scene, sim)
    assert len(q) > 100
    tip = scene.arm.end_effector(q[:200])
    assert np.linalg.norm(tip - scene.goal, axis=1).max() < 1e-6
    assert ((q >= scene.arm.lower) & (q <= scene.arm.upper)).all()


@pytest.mark.parametrize("name", sorted(SCENES))
def test_straight_paths_to_the_goal_often_collide(name):
    scene = load_scene(name)
    sim = BatchSim(scene, batch=1)
    rng = np.random.default_rng(5)
    goals = goal_solutions(scene, sim)
    starts = sample_starts(sim, rng, 80)
    s = np.linspace(0.0, 1.0, 40)[None, :, None]
    all_blocked, share = [], []
    for q0 in starts:
        chosen = goals[rng.choice(len(goals), 20)]
        path = q0 + s * (chosen[:, None, :] - q0)
        hit = sim.in_collision(path.reshape(-1, sim.n)).reshape(len(chosen), -1).any(axis=1)
        all_blocked.append(hit.all())
        share.append(hit.mean())
    assert 0.1 <= np.mean(all_blocked) <= 0.6  # measured 23-24 % (60 goals, 300 starts)
    assert np.mean(share) >= 0.2  # measured 38.5 % and 41.9 %


@pytest.mark.parametrize("name", sorted(SCENES))
def test_eq7_holds_the_stretched_arm_at_the_scene_time_step(name):
    scene = load_scene(name)
    n = scene.arm.n_joints
    sim = BatchSim(scene, batch=1, mode="position")
    stretched = np.zeros((64, n))
    stretched[:, 0] = np.linspace(-2.5, 2.5, 64)  # M(q) does not depend on joint 1's angle
    q0 = stretched[np.flatnonzero(~sim.in_collision(stretched))[0]]
    sim.set_state(np.arange(1), q0[None], np.full((1, n), 0.1))
    for _ in range(20):
        out = sim.step(np.zeros((1, n)))
        assert out.event[0] == 0
        assert np.abs(sim.dq).max() < 0.2  # at twice the dt it chatters at about 30 rad/s
