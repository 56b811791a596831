"""The native vector environment and the normalised spaces of the Gymnasium interface."""

from __future__ import annotations

import gymnasium
import numpy as np
import pinocchio as pin
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import armrl
from armrl.config import read_toml
from armrl.envs import spaces
from armrl.envs.spaces import (
    action_scale,
    default_max_torque,
    dynamics_key,
    physical,
    worst_case_torque,
)
from armrl.model.scene import DEFAULT_SCENE, data_path, load_scene, scene_from_table
from armrl.sim import EVENT_NAMES, BatchSim, StartSampler

LANES = 6


def make_scene(**tables) -> armrl.Scene:
    """The paper scene with other tables (``env={"max_torque": 3.0}``)."""
    table = {**read_toml(DEFAULT_SCENE), **tables}
    return scene_from_table(table, urdf=data_path("urdf", "two_link.urdf"))


@pytest.fixture(scope="module")
def scene() -> armrl.Scene:
    return armrl.load_scene()


def same(a, b) -> bool:
    """Equal arrays, or equal object arrays of arrays and None."""
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype != object:
        return a.shape == b.shape and np.array_equal(a, b)
    return len(a) == len(b) and all(
        (x is None and y is None) or (x is not None and y is not None and np.array_equal(x, y))
        for x, y in zip(a, b, strict=True)
    )


def same_info(a: dict, b: dict) -> bool:
    if set(a) != set(b):
        return False
    return all(same_info(a[k], b[k]) if isinstance(a[k], dict) else same(a[k], b[k]) for k in a)


@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
@pytest.mark.parametrize("control", ["torque", "position"])
def test_lanes_follow_sync_vector_env_of_arm_envs(control, mode):
    """Observations, rewards, flags and every info key, lane by lane, over restarts."""
    native = armrl.ArmVectorEnv(LANES, control=control, autoreset_mode=mode)
    envs = SyncVectorEnv(
        [lambda: armrl.ArmEnv(control=control) for _ in range(LANES)],
        autoreset_mode=AutoresetMode(mode),
    )
    a, b = native.reset(seed=5), envs.reset(seed=5)
    assert same(a[0], b[0]) and same_info(a[1], b[1])
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(250):
        action = rng.uniform(-1, 1, (LANES, 2)).astype(np.float32)
        a, b = native.step(action), envs.step(action)
        for x, y in zip(a[:4], b[:4], strict=True):
            assert same(x, y)
        assert same_info(a[4], b[4])
        ended += int((a[2] | a[3]).sum())
    assert ended > 50  # many trials ended and restarted on the way
    assert native.observation_space.contains(a[0])


def test_lane_i_is_an_arm_env_seeded_with_seed_plus_i():
    native = armrl.ArmVectorEnv(3, control="torque")
    obs, _ = native.reset(seed=40)
    actions = np.random.default_rng(1).uniform(-1, 1, (60, 3, 2))
    trace = [obs] + [native.step(a)[0] for a in actions]
    for lane in range(3):
        env = armrl.ArmEnv(control="torque")
        own = [env.reset(seed=40 + lane)[0]]
        done = False
        for a in actions[:, lane]:
            if done:  # NEXT_STEP: the step after the end restarts the lane
                own.append(env.reset()[0])
                done = False
                continue
            o, _, term, trunc, _ = env.step(a)
            own.append(o)
            done = term or trunc
        np.testing.assert_array_equal(np.array(trace)[:, lane], np.array(own))


def test_make_vec_builds_the_native_env_with_its_kwargs():
    env = gymnasium.make_vec("armrl/TwoLinkReach-v0", num_envs=4, control="position")
    assert isinstance(env, armrl.ArmVectorEnv)
    assert env.control == "position" and env.sim.batch == 4
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    same_step = gymnasium.make_vec("armrl/TwoLinkReach-v0", num_envs=2, autoreset_mode="SameStep")
    assert same_step.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert env.action_space.shape == (4, 2) and env.observation_space.shape == (4, 4)
    assert env.single_action_space == armrl.ArmEnv().action_space
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    obs, reward, term, trunc, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)
    assert reward.shape == term.shape == trunc.shape == (4,) and info["event"].shape == (4,)
    with pytest.raises(ValueError, match="autoreset_mode"):
        armrl.ArmVectorEnv(2, autoreset_mode="Disabled")


def test_seeds_reset_mask_and_given_angles():
    env = armrl.ArmVectorEnv(3)
    first, _ = env.reset(seed=[7, 8, 9])
    again, _ = env.reset(seed=7)
    np.testing.assert_array_equal(first, again)  # 7 + i
    with pytest.raises(ValueError, match="seeds"):
        env.reset(seed=[1, 2])
    env.step(np.ones((3, 2)))
    moved = env.sim.q.copy()
    obs, _ = env.reset(options={"reset_mask": np.array([False, True, False])})
    np.testing.assert_array_equal(env.sim.q[[0, 2]], moved[[0, 2]])
    assert not np.array_equal(env.sim.q[1], moved[1]) and (env.sim.dq[1] == 0).all()
    q = np.array([[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]])
    obs, _ = env.reset(options={"q": q})
    np.testing.assert_array_equal(obs[:, 0::2], q)
    with pytest.raises(ValueError, match="NaN or infinity"):
        env.step(np.array([[np.inf, 0.0], [0.0, 0.0], [0.0, 0.0]]))
    with pytest.raises(RuntimeError, match="reset"):
        armrl.ArmVectorEnv(1).step(np.zeros((1, 2)))


def test_next_step_restart_ignores_the_lanes_action():
    env = armrl.ArmVectorEnv(2, max_torque=np.inf)
    env.reset(seed=0)
    *_, term, trunc, info = env.step(np.array([[1.0, 1.0], [0.0, 0.0]]))
    while not (term[0] or trunc[0]):
        *_, term, trunc, info = env.step(np.array([[1.0, 1.0], [0.0, 0.0]]))
    steps = env.sim.steps.copy()
    obs, reward, term, trunc, info = env.step(np.array([[1.0, 1.0], [0.0, 0.0]]))
    assert reward[0] == 0.0 and not term[0] and not trunc[0] and info["event"][0] is None
    assert (obs[0, 1::2] == 0).all() and env.sim.steps[0] == 0  # a new start, at rest
    assert info["steps"][1] == steps[1] + 1  # the other lane stepped


@pytest.mark.parametrize("backend", ["numba", "pinocchio"])
def test_batch_step_of_active_lanes_only(scene, backend):
    sim = BatchSim(scene, batch=4, mode="torque", backend=backend)
    full = BatchSim(scene, batch=4, mode="torque", backend=backend)
    sampler = StartSampler(sim, [np.random.default_rng(k) for k in range(4)])
    sampler.reset(np.arange(4))
    full.set_state(np.arange(4), sim.q.copy())
    q, dq, steps = sim.q.copy(), sim.dq.copy(), sim.steps.copy()
    action = np.full((4, 2), 3.0)
    active = np.array([True, False, True, False])
    action[~active] = np.nan  # an inactive lane's action is not looked at
    res = sim.step(action, active)
    ref = full.step(np.full((4, 2), 3.0))
    np.testing.assert_array_equal(sim.q[~active], q[~active])
    np.testing.assert_array_equal(sim.dq[~active], dq[~active])
    np.testing.assert_array_equal(sim.steps, steps + active)
    np.testing.assert_array_equal(sim.q[active], full.q[active])
    np.testing.assert_array_equal(res.reward[active], ref.reward[active])
    assert (res.event[~active] == 0).all() and (res.reward[~active] == 0).all()
    assert not (res.terminated[~active] | res.truncated[~active]).any()
    with pytest.raises(ValueError, match="active"):
        sim.step(action, np.ones(3, dtype=bool))


def ended_events(info: dict, done: np.ndarray) -> np.ndarray:
    """The events of the lanes whose trial ended this step (SAME_STEP's ``final_info``)."""
    return info["final_info"]["event"][done] if done.any() else np.array([], dtype=object)


def random_trials(scene, control, lanes=64, steps=400):
    """Event counts of uniform random normalised actions, restarted as they end."""
    env = armrl.ArmVectorEnv(lanes, scene, control=control, autoreset_mode="SameStep")
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    counts = dict.fromkeys(EVENT_NAMES[1:], 0)
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(rng.uniform(-1, 1, (lanes, scene.arm.n_joints)))
        assert env.observation_space.contains(obs)
        for event in ended_events(info, term | trunc):
            counts[event] += 1
    return counts


@pytest.mark.parametrize("name", ["paper", "three_link", "four_link", "five_link"])
@pytest.mark.parametrize("control", ["torque", "position"])
def test_uniform_random_actions_rarely_blow_up(name, control):
    """The issue's measure, 64 lanes x 400 steps: under 1 % of trials blow up, and random
    exploration meets the obstacles (about 30 % of the trials with the URDF's 100 Nm)."""
    counts = random_trials(load_scene(name), control)
    trials = sum(counts.values())
    assert trials > 1000
    assert counts["blowup"] < 0.01 * trials
    assert counts["collision"] + counts["joint_limit"] > 0.5 * trials
    assert counts["collision"] > 0


def test_the_urdf_effort_range_blows_up_uniform_random_torques():
    """Why the default scale: the whole 100 Nm of the paper arm's URDF blows up ~30 %."""
    scene = load_scene("paper")
    env_counts = random_trials(scene, "torque", lanes=32, steps=200)
    assert env_counts["blowup"] < 0.01 * sum(env_counts.values())
    wide = armrl.ArmVectorEnv(32, scene, max_torque=np.inf, autoreset_mode="SameStep")
    wide.reset(seed=0)
    rng, blowups, trials = np.random.default_rng(1), 0, 0
    for _ in range(200):
        _, _, term, trunc, info = wide.step(rng.uniform(-1, 1, (32, 2)))
        ended = ended_events(info, term | trunc)
        trials += len(ended)
        blowups += int((ended == "blowup").sum())
    assert blowups > 0.15 * trials


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.int64])
def test_physical_clips_then_scales_without_touching_its_input(dtype):
    rng = np.random.default_rng(0)
    action = (rng.uniform(-3.0, 3.0, (50, 3)) * (3 if dtype is np.int64 else 1)).astype(dtype)
    before = action.copy()
    scale = np.array([7.0, 0.5, 100.0])
    out = physical(action, scale)
    np.testing.assert_array_equal(out, np.clip(action.astype(float), -1.0, 1.0) * scale)
    assert out.dtype == np.float64 and (np.abs(action) > 1).any()
    np.testing.assert_array_equal(action, before)
    np.testing.assert_array_equal(physical([[0.5, -2.0, 1.0]], scale), [[3.5, -0.5, 100.0]])
    strided = action[:, ::2]  # not C-contiguous
    np.testing.assert_array_equal(
        physical(strided, scale[::2]), np.clip(strided.astype(float), -1.0, 1.0) * scale[::2]
    )


def test_action_scale_defaults_and_overrides():
    paper = load_scene("paper")
    torque = default_max_torque(paper)
    assert 6.0 < torque < 8.0  # 7.0 Nm: the value docs/baselines.md gives
    np.testing.assert_allclose(action_scale(paper, "torque"), [torque, torque])
    np.testing.assert_array_equal(action_scale(paper, "torque", 2.5), [2.5, 2.5])
    np.testing.assert_array_equal(action_scale(paper, "torque", np.inf), paper.arm.effort)
    np.testing.assert_array_equal(action_scale(paper, "position"), [1.0, 1.0])
    set_by_scene = make_scene(env={"max_torque": 3.0})
    np.testing.assert_array_equal(armrl.ArmEnv(set_by_scene).action_scale, [3.0, 3.0])
    assert 3.5 < default_max_torque(load_scene("four_link")) < 4.5
    with pytest.raises(ValueError, match="control"):
        action_scale(paper, "velocity")
    with pytest.raises(armrl.SceneError, match="env.max_torque"):
        make_scene(env={"max_torque": -1.0})


def test_a_full_torque_step_from_rest_stays_under_half_the_blowup_speed():
    """The guarantee default_max_torque is built on, checked by Pinocchio's ABA."""
    scene = load_scene("four_link")
    arm, torque = scene.arm, default_max_torque(scene)
    rng = np.random.default_rng(3)
    q = rng.uniform(arm.lower, arm.upper, (300, arm.n_joints))
    signs = rng.choice([-1.0, 1.0], (300, arm.n_joints))
    ddq = arm.forward_dynamics(q, np.zeros_like(q), signs * torque)
    assert (np.abs(ddq) * scene.control_period <= scene.config.sim.max_speed / 2 + 1e-9).all()


def test_the_bound_holds_with_gravity_in_the_plane():
    """With gravity in the arm's plane the torque leaves it its share of the bound; where
    gravity takes more than half, the torque is what holds the arm up."""
    sim = {"dt": 0.005, "substeps": 10, "max_steps": 100}
    weak = make_scene(sim={**sim, "gravity": [0.0, -1.0, 0.0]})
    arm, torque = weak.arm, default_max_torque(weak)
    rng = np.random.default_rng(4)
    q = rng.uniform(arm.lower, arm.upper, (300, arm.n_joints))
    signs = rng.choice([-1.0, 1.0], (300, arm.n_joints))
    ddq = arm.forward_dynamics(q, np.zeros_like(q), signs * torque)
    assert 5.5 < torque < default_max_torque(load_scene("paper"))
    assert (np.abs(ddq) * weak.control_period <= weak.config.sim.max_speed / 2 + 1e-9).all()
    strong = make_scene(sim={**sim, "gravity": [0.0, -9.81, 0.0]})
    model = strong.arm.model
    data = model.createData()
    hold = max(np.abs(pin.computeGeneralizedGravity(model, data, x)).max() for x in q)
    # 7.0 Nm less 4.9 Nm of gravity is under the 4.9 Nm that hold the arm up
    assert default_max_torque(strong) == pytest.approx(hold, rel=0.02)


def test_the_default_torque_is_remembered_per_arm_dynamics(monkeypatch):
    """Computed once per arm's dynamics (an env is cheap to build), and told apart by what
    it depends on: the same for a reloaded scene, another for another gravity or speed."""
    calls = []
    monkeypatch.setattr(spaces, "worst_case_torque", lambda *a: calls.append(a) or 1.25)
    fresh = [make_scene(sim={"dt": 0.005, "substeps": 10, "max_steps": 100,
                             "max_speed": 37.0}) for _ in range(2)]  # fmt: skip
    assert [default_max_torque(s) for s in (*fresh, *fresh)] == [1.25] * 4 and len(calls) == 1
    monkeypatch.undo()
    paper, again = load_scene("paper"), load_scene("paper")
    assert dynamics_key(paper, 2000) == dynamics_key(again, 2000) != dynamics_key(paper, 100)
    sim = {"dt": 0.005, "substeps": 10, "max_steps": 100}
    others = [make_scene(sim={**sim, "gravity": [0.0, -1.0, 0.0]}),
              make_scene(sim={**sim, "max_speed": 50.0}), load_scene("four_link")]  # fmt: skip
    keys = {dynamics_key(scene, 2000) for scene in [paper, *others]}
    assert len(keys) == 4
    for scene in [again, *others]:
        assert default_max_torque(scene) == worst_case_torque(scene)


def test_masked_and_partial_seeding_as_sync_vector_env():
    """Only restarted lanes are reseeded; None in a seed list keeps the lane's generator;
    the info masks are the restarted lanes."""
    native = armrl.ArmVectorEnv(3)
    envs = SyncVectorEnv([lambda: armrl.ArmEnv() for _ in range(3)])
    mask = np.array([True, False, True])
    calls = [
        {"seed": 11},
        {"seed": [None, 4, None]},
        {"seed": 20, "options": {"reset_mask": mask}},
        {},
        {"seed": [3, None, None], "options": {"reset_mask": mask}},
    ]
    for kwargs in calls:
        a, b = native.reset(**kwargs), envs.reset(**kwargs)
        assert same(a[0], b[0]) and same_info(a[1], b[1]), kwargs
    np.testing.assert_array_equal(a[1]["_event"], mask)
    for bad in (np.array([1, 0, 1]), np.zeros(3, dtype=bool), np.ones(2, dtype=bool)):
        with pytest.raises(ValueError, match="reset_mask"):
            native.reset(options={"reset_mask": bad})


def test_next_step_ignores_a_restarting_lanes_nan_action():
    env = armrl.ArmVectorEnv(2, max_torque=np.inf)
    env.reset(seed=0)
    term = trunc = np.zeros(2, dtype=bool)
    while not (term[0] or trunc[0]):
        *_, term, trunc, _ = env.step(np.array([[1.0, 1.0], [0.0, 0.0]]))
    env.step(np.array([[np.nan, np.nan], [0.0, 0.0]]))  # lane 0 restarts: not looked at
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([[np.nan, 0.0], [0.0, 0.0]]))


def test_gymnasiums_checks_on_the_vector_env():
    """What gymnasium.utils.env_checker.check_env checks of an Env, on the vector env:
    seeded determinism of reset and step, fresh (not reused) returned arrays, the reset
    return type, and every observation inside the batched space."""
    from gymnasium.utils.env_checker import data_equivalence
    from gymnasium.utils.passive_env_checker import check_action_space, check_observation_space

    env = armrl.ArmVectorEnv(4)
    check_observation_space(env.single_observation_space)
    check_action_space(env.single_action_space)
    actions = np.random.default_rng(2).uniform(-1, 1, (30, 4, 2))
    runs = []
    for _ in range(2):
        obs, info = env.reset(seed=123)
        assert isinstance(obs, np.ndarray) and isinstance(info, dict)
        trace = [(obs, info)]
        for a in actions:
            trace.append(env.step(a))
            assert env.observation_space.contains(trace[-1][0])
        runs.append(trace)
    assert data_equivalence(runs[0], runs[1], exact=True)
    first, second = runs[0][1], runs[0][2]
    for x, y in zip(first[:4], second[:4], strict=True):
        assert not np.shares_memory(x, y)


@pytest.mark.parametrize("env_id", sorted(armrl.ENV_IDS))
def test_each_packaged_scene_has_an_id_for_make_and_make_vec(env_id):
    scene = load_scene(armrl.ENV_IDS[env_id])
    n = scene.arm.n_joints
    env = gymnasium.make(env_id, control="position")
    check_env(env.unwrapped)
    vec = gymnasium.make_vec(env_id, num_envs=2, control="position")
    assert isinstance(vec, armrl.ArmVectorEnv) and vec.observation_space.shape == (2, 2 * n)
    assert env.unwrapped.scene.path == vec.scene.path == scene.path
    obs, _ = env.reset(seed=5)
    lanes, _ = vec.reset(seed=5)
    np.testing.assert_array_equal(lanes[0], obs)
    for action in np.random.default_rng(1).uniform(-0.5, 0.5, (6, n)).astype(np.float32):
        obs, reward, terminated, truncated, _ = env.step(action)
        lanes, rewards, *_ = vec.step(np.stack([action, action]))
        np.testing.assert_array_equal(lanes[0], obs)
        assert rewards[0] == reward
        if terminated or truncated:
            break
    other = gymnasium.make(env_id, scene="paper").unwrapped  # scene= still picks any scene
    assert other.scene.arm.n_joints == 2
