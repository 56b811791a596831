"""The planner-guided reference of issue 15 (armrl.tools.planner): the evaluation's
starts, collision-free paths by an independent dense check, goal configurations that
reach, trials through the PD controller that reach the goal, determinism."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from armrl.model.scene import load_scene
from armrl.sim import BatchSim, StartSampler
from armrl.sim.events import GOAL
from armrl.tools import planner
from armrl.train import trainer
from armrl.train.presets import preset

SCENES = Path(__file__).resolve().parents[1] / "scenes"


@pytest.fixture(scope="module", params=["paper", "three_link"])
def scene(request):
    return load_scene(SCENES / f"{request.param}.toml")


@pytest.fixture(scope="module")
def result(scene):
    return planner.reference(scene, starts=12, samples=600, rng_seed=3)


def test_starts_are_those_evaluate_meets(monkeypatch):
    """evaluate's own StartSampler, recorded at every refill: lane 1's starts over 70
    trials (past the first block of 64) are evaluation_starts(lane=1)'s."""
    scene = load_scene(SCENES / "paper.toml")
    blocks: list[list[np.ndarray]] = [[], []]

    class Recording(StartSampler):
        def reset(self, lanes):
            super().reset(lanes)
            buf, _ = self.buffers()
            for lane in range(2):
                if not blocks[lane] or not np.array_equal(blocks[lane][-1], buf[lane]):
                    blocks[lane].append(buf[lane].copy())

    agent = trainer.Trainer(preset("q-pos", seeds=2, trials=1), scene).agent
    monkeypatch.setattr(trainer, "StartSampler", Recording)
    trainer.evaluate(scene, agent, "position", 70, greedy=True, seed=77)
    for lane in range(2):
        seen = np.concatenate(blocks[lane])
        assert len(seen) >= 128  # the refill happened
        mine = planner.evaluation_starts(scene, len(seen), seed=77, lane=lane)
        np.testing.assert_array_equal(mine, seen)
    assert not np.array_equal(blocks[0][0], blocks[1][0])  # lanes differ


def test_goal_configurations_reach_and_are_free(scene):
    sim = BatchSim(scene, 1)
    goals = planner.goal_configurations(sim, np.random.default_rng(1), 50)
    assert len(goals) >= 25
    tip = scene.arm.end_effector(goals)
    assert (np.linalg.norm(tip - scene.goal, axis=1) <= scene.config.goal.tolerance).all()
    assert not sim.in_collision(goals).any()
    assert ((goals >= scene.arm.lower) & (goals <= scene.arm.upper)).all()


def test_every_path_is_free_by_an_independent_dense_check(scene, result):
    """Re-checked by the planar model's exact distances (not coal, which the planner's
    own final check uses) at 5x the planner's resolution, inside the joint limits, from
    the start to a goal configuration."""
    sim = BatchSim(scene, 1)
    arm, tol = scene.arm, scene.config.goal.tolerance
    assert result.planned.sum() >= 11
    for start, path in zip(result.starts, result.paths, strict=True):
        if path is None:
            continue
        np.testing.assert_array_equal(path[0], start)
        dense = np.concatenate(
            [
                np.linspace(a, b, 5 * int(np.ceil(np.abs(b - a).max() / 0.002)) + 2)
                for a, b in zip(path[:-1], path[1:], strict=True)
            ]  # fmt: skip
        )
        assert (sim.stepper.checker.distances(dense).min(axis=1) > 0).all()
        assert ((dense >= arm.lower) & (dense <= arm.upper)).all()
        assert np.linalg.norm(arm.end_effector(path[-1]) - scene.goal) <= tol


def test_joint_step_bounds_the_motion_of_the_arm(scene):
    """No point of the drawn arm (cylinder axes) moves farther than the resolution for a
    step of joint_step in max-norm, in any direction."""
    arm = scene.arm
    step = planner.joint_step(arm, 0.01)
    rng = np.random.default_rng(0)
    q = rng.uniform(arm.lower, arm.upper, (2000, arm.n_joints))
    dq = step * rng.choice([-1.0, 1.0], q.shape)
    moved = np.linalg.norm(arm.segments(q + dq) - arm.segments(q), axis=-1).max()
    assert 0.3 * 0.01 < moved <= 0.01


def test_most_executed_trials_reach_the_goal(result):
    s = result.summary()
    assert s["successes"] >= 0.8 * s["starts"]
    assert (result.steps[result.events == GOAL] >= 1).all()
    assert (result.steps <= 100).all()
    assert sum(s[f"events_{k}"] for k in ("goal", "collision", "joint_limit",
                                          "timeout", "blowup")) == s["planned"]  # fmt: skip
    assert 1 <= s["mean_steps"] < 40 and s["mean_length"] > 0


def test_fixed_seed_gives_the_same_reference(scene, result):
    again = planner.reference(scene, starts=12, samples=600, rng_seed=3)
    np.testing.assert_array_equal(again.steps, result.steps)
    np.testing.assert_array_equal(again.events, result.events)
    for a, b in zip(again.paths, result.paths, strict=True):
        np.testing.assert_array_equal(a, b)
