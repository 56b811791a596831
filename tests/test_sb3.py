"""SB3 on the batched simulator: armrl.sb3's VecEnv against SB3's own DummyVecEnv."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import armrl

pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.env_checker import check_env  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv, VecCheckNan, VecMonitor  # noqa: E402

from armrl.sb3 import ArmVecEnv, make_vec_env  # noqa: E402

LANES = 6


def equal(a, b) -> bool:
    if isinstance(a, (str, type(None), int)):
        return type(a) is type(b) and a == b
    return np.array_equal(a, b)


@pytest.mark.parametrize("control", ["torque", "position"])
def test_lanes_follow_dummy_vec_env_of_arm_envs(control):
    """Observations, rewards, dones, infos (terminal_observation, TimeLimit.truncated)
    and reset_infos, lane by lane, over many restarts."""
    ours = ArmVecEnv(LANES, control=control)
    theirs = DummyVecEnv([lambda: armrl.ArmEnv(control=control) for _ in range(LANES)])
    ours.seed(3)
    theirs.seed(3)
    np.testing.assert_array_equal(ours.reset(), theirs.reset())
    rng = np.random.default_rng(1)
    dones = 0
    for _ in range(250):
        action = rng.uniform(-1, 1, (LANES, 2)).astype(np.float32)
        a, b = ours.step(action), theirs.step(action)
        for x, y in zip(a[:3], b[:3], strict=True):
            np.testing.assert_array_equal(x, y)
            assert x.dtype == y.dtype
        for mine, other in zip(a[3] + ours.reset_infos, b[3] + theirs.reset_infos, strict=True):
            assert mine.keys() == other.keys()
            assert all(equal(mine[k], other[k]) for k in mine)
        dones += int(a[2].sum())
    assert dones > 50
    truncated = [i["TimeLimit.truncated"] for i in a[3]]
    assert all(isinstance(t, bool) for t in truncated)


def test_timeouts_are_marked_truncated():
    env = ArmVecEnv(2, control="position")
    env.set_options({"q": [0.5, -1.0]})
    env.reset()
    for _ in range(100):
        obs, reward, done, infos = env.step(np.zeros((2, 2)))  # hold still: a timeout
    assert done.all()
    assert all(i["TimeLimit.truncated"] and i["event"] == "timeout" for i in infos)
    np.testing.assert_allclose(infos[0]["terminal_observation"][0::2], [0.5, -1.0], atol=1e-9)
    with pytest.raises(ValueError, match="every lane"):
        env.set_options([{"q": [0.5, -1.0]}, {}])
        env.reset()


@pytest.mark.parametrize("control", ["torque", "position"])
def test_sb3_env_checker_passes_on_the_lanes_env(control):
    """SB3's checker takes a gymnasium.Env: the ArmEnv every lane follows."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(armrl.ArmEnv(control=control), warn=True)


def test_make_vec_env_is_reproducible_and_finite():
    """Two VecEnvs of one seed run the same trials, another seed other ones, and SB3's
    VecCheckNan finds no NaN or infinity in the actions, observations or rewards."""
    envs = [VecCheckNan(make_vec_env(4, seed=5), raise_exception=True) for _ in range(2)]
    first = [env.reset() for env in envs]
    np.testing.assert_array_equal(*first)
    assert not np.array_equal(make_vec_env(4, seed=6).reset(), first[0])
    rng = np.random.default_rng(2)
    dones = 0
    for _ in range(200):
        action = rng.uniform(-1, 1, (4, 2)).astype(np.float32)
        a, b = (env.step(action) for env in envs)
        for x, y in zip(a[:3], b[:3], strict=True):
            np.testing.assert_array_equal(x, y)
        dones += int(a[2].sum())
    assert dones > 20


def test_ppo_trains_on_make_vec_env(tmp_path, monkeypatch):
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path))  # not an SB3-<date> folder in /tmp
    env = make_vec_env(8, seed=0, control="torque")
    assert isinstance(env, VecMonitor) and isinstance(env.venv, ArmVecEnv)
    assert env.get_attr("control") == ["torque"] * 8
    assert env.get_attr("action_space", [0]) == [armrl.ArmEnv().action_space]
    assert env.env_method("close") == [None] * 8
    with pytest.raises(ValueError, match="all or none"):
        env.set_attr("control", "position", indices=[2])
    assert env.env_is_wrapped(VecMonitor) == [False] * 8
    model = PPO("MlpPolicy", env, n_steps=128, batch_size=256, n_epochs=2, seed=0)
    model.learn(3072)
    assert model.num_timesteps >= 3072
    assert len(model.ep_info_buffer) > 50  # VecMonitor saw the trials end
    assert all(np.isfinite(e["r"]) for e in model.ep_info_buffer)
    obs = env.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (8, 2) and env.action_space.contains(action[0])
    env.close()
