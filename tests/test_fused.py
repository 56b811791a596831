"""Tests of the compiled training and evaluation loop (:mod:`armrl.train.fused`).

The fused kernels must give bit for bit what the Python loop
(:func:`armrl.train.loop.step_loop`, one ``act``/``step``/``learn`` round trip per
control step) gives: the metric rows, the learners' weights, queues and random
streams, and the start samplers' buffers, for all four experiments, several lanes,
the two-link and the three-link (hashed CMAC) scenes, with and without an
``on_step`` callback (called every step, every ``k`` steps, or when it asks; it sees
the lane's angles, step counter and last final state as the Python loop shows them,
and every lane's state is the same at each call whether the lanes ran one after the
other between calls or in lockstep),
and in the greedy and exploring evaluations.  The Q agent's state value kernel is numpy's
formula bit for bit, and the planar screening of start states gives the answers of
coal and Pinocchio.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from armrl.learn.agents import make_agent
from armrl.learn.qlearning import QAgent, QConfig
from armrl.learn.tiles import CMACConfig
from armrl.model.scene import data_path, load_scene
from armrl.train import fused as fastloop
from armrl.train.presets import EXPERIMENTS, preset
from armrl.train.trainer import Trainer, evaluate


@pytest.fixture(scope="module")
def paper_scene():
    return load_scene()


@pytest.fixture(scope="module")
def three_link_scene():
    return load_scene(data_path("scenes", "three_link.toml"))


def python_loop(monkeypatch) -> None:
    monkeypatch.setattr(fastloop, "supported", lambda sim, agent: False)


def trained(scene, name: str, cycles: int = 2, on_step=None, **overrides) -> Trainer:
    cfg = preset(name, **{"trials": 40, "seeds": 3, "seed": 11, **overrides})
    trainer = Trainer(cfg, scene)
    for _ in range(cycles):
        trainer.run_cycle(on_step)
    return trainer


def assert_same(a: Trainer, b: Trainer) -> None:
    assert a.rows == b.rows
    assert a.total_steps == b.total_steps
    for key, value in a.agent.state().items():
        np.testing.assert_array_equal(b.agent.state()[key], value, err_msg=key)
    for key, value in a.sampler.state().items():
        np.testing.assert_array_equal(b.sampler.state()[key], value, err_msg=key)


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_fused_training_equals_the_python_loop(paper_scene, monkeypatch, name):
    fused = trained(paper_scene, name)
    assert fastloop.supported(fused.sim, fused.agent)
    # 3 lanes x 2 cycles x 40 trials: more than one block of 64 starts per lane
    assert fused.sampler.state()["pos"].min() < 40
    with monkeypatch.context() as m:
        python_loop(m)
        reference = trained(paper_scene, name)
    assert_same(fused, reference)
    assert sum(r["collisions"] + r["joint_limits"] for r in fused.rows) > 0


@pytest.mark.parametrize("name", ["ahc-tor", "q-pos"])
def test_fused_training_on_three_links(three_link_scene, monkeypatch, name):
    fused = trained(three_link_scene, name, cycles=1, trials=25)
    assert fused.agent.coder.hashed
    with monkeypatch.context() as m:
        python_loop(m)
        reference = trained(three_link_scene, name, cycles=1, trials=25)
    assert_same(fused, reference)


@pytest.mark.parametrize("name", ["ahc-pos", "q-tor"])
@pytest.mark.parametrize("groups", [("joints:2", "pairs:1"), ("tip:4",)])
def test_fused_training_with_tiling_groups_and_tip_inputs(
    three_link_scene, monkeypatch, name, groups
):
    """Mixed-order tilings and the tip inputs (CMACConfig.groups) train bit for bit alike in
    the compiled loop and the reference loop."""
    agent = preset(name).agent
    agent = dataclasses.replace(agent, cmac=dataclasses.replace(agent.cmac, groups=groups))
    fused = trained(three_link_scene, name, cycles=1, trials=25, agent=agent)
    assert fused.agent.tip_inputs == ("tip:4" in groups)
    with monkeypatch.context() as m:
        python_loop(m)
        reference = trained(three_link_scene, name, cycles=1, trials=25, agent=agent)
    assert_same(fused, reference)


@pytest.mark.parametrize("every", [1, 7])
def test_on_step_hears_every_step_or_every_kth(paper_scene, monkeypatch, every):
    def run() -> tuple[Trainer, list[tuple[int, int]]]:
        calls: list[tuple[int, int]] = []
        trainer = Trainer(preset("q-tor", trials=30, seeds=2, seed=4), paper_scene)
        trainer.run_cycle(lambda trials, successes: calls.append((trials, successes)), every)
        return trainer, calls

    fused, fused_calls = run()
    with monkeypatch.context() as m:
        python_loop(m)
        reference, calls = run()
    assert_same(fused, reference)
    # a call per `every` control steps of the longest lane, and one after the last step
    longest = max(r["steps"] for r in fused.rows)
    assert len(fused_calls) == -(-longest // every)
    assert fused_calls == calls
    assert fused_calls[-1][0] == 2 * 30
    # and the callback does not change the training
    assert_same(fused, trained(paper_scene, "q-tor", cycles=1, trials=30, seeds=2, seed=4))


def test_on_step_answers_set_the_next_call(paper_scene, monkeypatch):
    """A callback that answers ``k`` is called again ``k`` steps later (live views)."""

    def run() -> tuple[Trainer, list[tuple[int, int]]]:
        calls: list[tuple[int, int]] = []
        answers = iter([1, 1, 5, None, 13, True, 0, 2] * 1000)

        def on_step(trials: int, successes: int):
            calls.append((trials, successes))
            return next(answers)

        trainer = Trainer(preset("ahc-tor", trials=30, seeds=3, seed=2), paper_scene)
        trainer.run_cycle(on_step, every=3)
        return trainer, calls

    fused, fused_calls = run()
    with monkeypatch.context() as m:
        python_loop(m)
        reference, calls = run()
    assert_same(fused, reference)
    assert fused_calls == calls and len(calls) > 10


@pytest.mark.parametrize("every", [1, 7])
@pytest.mark.parametrize("name", ["ahc-tor", "q-pos"])
def test_on_step_sees_the_state_the_python_loop_shows(paper_scene, monkeypatch, name, every):
    """What a live view reads at each call: every lane's angles, trial step and the state
    its last trial ended in (three lanes, which end their trials at different steps: both
    loops leave a finished lane where it stopped), with calls every step (lockstep) and
    every 7 (lane-major between calls)."""

    def run() -> list[tuple]:
        trainer = Trainer(preset(name, trials=20, seeds=3, seed=5), paper_scene)
        sim, seen = trainer.sim, []
        on_step = lambda *_: seen.append((*sim.q.ravel(), *sim.steps, *sim.end_q.ravel()))  # noqa: E731
        trainer.run_cycle(on_step, every)
        return seen

    fused = run()
    with monkeypatch.context() as m:
        python_loop(m)
        reference = run()
    assert len(fused) > 20 // every
    np.testing.assert_array_equal(np.array(fused), np.array(reference))
    if every == 1:
        ends = {row[9:11] for row in fused}  # lane 0's end_q
        assert len(ends) == 21  # zeros before the first trial ended, then one per trial


@pytest.mark.parametrize("name", ["ahc-pos", "q-tor"])
def test_lane_major_and_lockstep_agree_at_every_call(paper_scene, monkeypatch, name):
    """Between two ``on_step`` calls the lanes run one after the other (lane-major) or,
    for calls closer than ``LANE_MAJOR_STEPS``, in lockstep: at every call both orders
    leave every lane in the same state (angles, velocities, step, final state), the
    callback hears the same totals, and training ends bit for bit the same, also when
    lanes wait for new starts within a chunk and finish at different times."""
    answers = [1, 1, 5, None, 13, 2, 40, 1, 3, 64]

    def run(lane_major: bool) -> tuple[Trainer, list[tuple]]:
        # 70 trials: every lane uses up its block of 64 starts and waits for a refill
        trainer = Trainer(preset(name, trials=70, seeds=4, seed=9), paper_scene)
        sim, seen, k = trainer.sim, [], iter(answers * 10**4)

        def on_step(trials: int, successes: int):
            seen.append((trials, successes, sim.q.tolist(), sim.dq.tolist(),
                         sim.steps.tolist(), sim.end_q.tolist()))  # fmt: skip
            return next(k)

        with monkeypatch.context() as m:
            m.setattr(fastloop, "LANE_MAJOR_STEPS", 1 if lane_major else 10**18)
            trainer.run_cycle(on_step, every=11)
        return trainer, seen

    (major, major_seen), (lockstep, lockstep_seen) = run(True), run(False)
    assert_same(major, lockstep)
    assert len(major_seen) > 20 and major_seen == lockstep_seen
    assert len({r["steps"] for r in major.rows}) > 1  # and finished at different times
    assert_same(major, trained(paper_scene, name, cycles=1, trials=70, seeds=4, seed=9))


@pytest.mark.parametrize("name", ["ahc-pos", "q-tor"])
@pytest.mark.parametrize("greedy", [False, True])
def test_fused_evaluation_equals_the_python_loop(paper_scene, monkeypatch, name, greedy):
    agent = trained(paper_scene, name, cycles=1).agent
    control = preset(name).control
    fused = evaluate(paper_scene, agent, control, 30, greedy=greedy, seed=3)
    with monkeypatch.context() as m:
        python_loop(m)
        reference = evaluate(paper_scene, agent, control, 30, greedy=greedy, seed=3)
    assert fused.keys() == reference.keys()
    for key, value in fused.items():
        np.testing.assert_array_equal(reference[key], value, err_msg=key)


def test_non_finite_actions_raise_in_the_fused_loop(paper_scene):
    trainer = Trainer(preset("ahc-tor", trials=5, seeds=2), paper_scene)
    trainer.agent.weights[1, 1:] = np.nan  # lane 1's actor
    with pytest.raises(ValueError, match="NaN or infinity"):
        trainer.run_cycle()


@pytest.mark.parametrize("dtype", ["float32", "float64"])
@pytest.mark.parametrize("joints", [1, 2, 3])
def test_q_value_kernel_is_numpys_formula(dtype, joints):
    config = QConfig(actions=(-1.0, 0.0, 0.5, 1.0), cmac=CMACConfig(dtype=dtype))
    lower, upper = np.full(joints, -2.0), np.full(joints, 2.0)
    agent = make_agent(config, lower, upper, np.arange(6))
    assert isinstance(agent, QAgent)
    rng = np.random.default_rng(joints)
    agent.weights[...] = rng.normal(0.0, 10.0 ** rng.uniform(-3, 1, agent.weights.shape))
    obs = rng.uniform(-2.5, 2.5, (6, 2 * joints))
    expected = agent.q_values(obs).max(axis=2).mean(axis=1)
    got = agent.value(obs)
    assert got.dtype == expected.dtype == np.dtype(dtype)
    np.testing.assert_array_equal(got, expected)
    agent.weights[2, 0, :, 1] = np.nan
    nan_lane = agent.value(obs)
    assert np.isnan(nan_lane[2]) and np.isnan(agent.q_values(obs).max(axis=2).mean(axis=1)[2])


@pytest.mark.parametrize("scene_name", ["paper", "three_link"])
def test_start_screening_equals_the_reference_checks(scene_name):
    """The planar screening of start states answers as coal and Pinocchio do, also next
    to contact and to the distance limit, where it defers to them."""
    from armrl.sim import BatchSim
    from armrl.sim.starts import valid_starts, valid_starts_reference

    scene = load_scene(data_path("scenes", f"{scene_name}.toml"))
    sim = BatchSim(scene, 1)
    arm, rng = scene.arm, np.random.default_rng(8)
    far = 2 * scene.config.goal.tolerance
    q = rng.uniform(arm.lower, arm.upper, (20000, arm.n_joints))
    # and pairs bisected onto contact (planar answer), moved by +-1e-9 .. 1e-3 rad
    checker = sim.stepper.checker
    free, hit = q[:4000], q[4000:8000]
    keep = ~checker.any_collision(free) & checker.any_collision(hit)
    free, hit = free[keep][:300], hit[keep][:300]
    lo, hi = np.zeros(len(free)), np.ones(len(free))
    for _ in range(40):
        mid = (lo + hi) / 2
        touch = checker.any_collision(free + mid[:, None] * (hit - free))
        hi, lo = np.where(touch, mid, hi), np.where(touch, lo, mid)
    offsets = rng.choice([-1e-3, -1e-6, -1e-9, 0.0, 1e-9, 1e-6, 1e-3], len(free))
    edge = free + np.clip(hi + offsets, 0, 1)[:, None] * (hit - free)
    q = np.ascontiguousarray(np.vstack([q, edge]))
    ok, unsure = sim.stepper.screen_starts(q, scene.goal, far, 1e-4)
    assert unsure[-len(edge) :].mean() > 0.5  # the bisected ones are left to the reference
    np.testing.assert_array_equal(valid_starts(sim, q), valid_starts_reference(sim, q))
