"""Stable-Baselines3 on the batched simulator: :func:`make_vec_env` and :class:`ArmVecEnv`.

Install with ``pip install "armrl[sb3]"`` (Stable-Baselines3 and torch; on a machine
without a GPU, install torch's CPU build first).  Then::

    from stable_baselines3 import SAC
    from armrl.sb3 import make_vec_env

    env = make_vec_env(16, control="torque")
    SAC("MlpPolicy", env).learn(100_000)

Every lane is a trial of :class:`~armrl.envs.ArmEnv`, all of them stepped by one call of
the compiled simulator (:class:`~armrl.envs.ArmVectorEnv`), where SB3's ``DummyVecEnv``
of ``ArmEnv`` would step them one by one in Python.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

from armrl.envs.vector_env import ArmVectorEnv
from armrl.model.scene import Scene

try:
    from stable_baselines3.common.vec_env import VecEnv, VecMonitor
except ImportError as exc:  # pragma: no cover - the optional extra is missing
    raise ImportError(
        'armrl.sb3 needs Stable-Baselines3 and torch: pip install "armrl[sb3]"'
    ) from exc

_INFO_KEYS = ("event", "hit", "end_effector", "steps")


class ArmVecEnv(VecEnv):
    """An SB3 ``VecEnv`` of ``num_envs`` lanes of :class:`~armrl.envs.ArmEnv`.

    It follows SB3's rules for a custom VecEnv, as its ``DummyVecEnv`` of ``ArmEnv`` does,
    lane by lane (``tests/test_sb3.py``): :meth:`reset` returns only the observations (the
    infos go to ``reset_infos``); a lane whose trial ends is restarted within the step,
    its info holding ``terminal_observation`` and ``TimeLimit.truncated`` (a timeout);
    :meth:`seed` seeds lane ``i`` with ``seed + i`` at the next :meth:`reset`, and
    ``set_options`` passes ``{"q": angles}`` to it.

    Parameters
    ----------
    num_envs
        Lanes.
    scene, control, max_torque
        As :class:`~armrl.envs.ArmEnv`'s.
    threads
        Threads the lanes are split over (0: every core).
    render_mode
        ``None`` or ``"rgb_array"``: :meth:`get_images` gives every lane's frame, which
        SB3's ``render`` tiles into one picture (and ``VecVideoRecorder`` records).
    """

    def __init__(
        self,
        num_envs: int,
        scene: Scene | str | os.PathLike | None = None,
        control: str = "torque",
        max_torque: float | None = None,
        threads: int = 0,
        render_mode: str | None = None,
    ) -> None:
        self.env = ArmVectorEnv(num_envs, scene, control, max_torque, AutoresetMode.SAME_STEP,
                                render_mode, threads)  # fmt: skip
        super().__init__(num_envs, self.env.single_observation_space, self.env.single_action_space)
        # SB3's VecEnv keeps only render_modes; VecVideoRecorder reads render_fps here
        self.metadata = {**self.metadata, "render_fps": self.env.metadata["render_fps"]}
        self._actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        """Restart every lane; seeds and options set since the last reset apply once."""
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        qs = [o.get("q") for o in self._options]
        options = None
        if any(q is not None for q in qs):
            if any(q is None for q in qs):
                raise ValueError("set_options: give every lane its 'q', or none")
            options = {"q": np.asarray(qs, dtype=float)}
        obs, info = self.env.reset(seed=seeds, options=options)
        self.reset_infos = _lanes(info, self.num_envs)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        """Keep the actions ``(B, n)`` for :meth:`step_wait`."""
        self._actions = np.asarray(actions)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """Step every lane; restart those whose trial ended."""
        obs, reward, terminated, truncated, info = self.env.step(self._actions)
        done = terminated | truncated
        ended = info.get("final_info", {})
        infos = _lanes(info, self.num_envs)
        for lane in np.flatnonzero(done):  # the step's own info, as DummyVecEnv keeps it
            infos[lane] = _lane(ended, lane)
            infos[lane]["terminal_observation"] = info["final_obs"][lane]
            self.reset_infos[lane] = _lane(info, lane)
        for lane, item in enumerate(infos):
            item["TimeLimit.truncated"] = bool(truncated[lane] and not terminated[lane])
        return obs, reward.astype(np.float32), done, infos

    def close(self) -> None:
        """Close the vector environment."""
        self.env.close()

    def get_images(self) -> list[np.ndarray | None]:
        """Every lane's frame with ``render_mode="rgb_array"``; else a ``None`` a lane."""
        if self.render_mode is None:
            return [None] * self.num_envs
        return list(self.env.render())

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        """The attribute, once per lane asked for: the single-lane spaces for
        ``observation_space`` and ``action_space``, else the vector environment's."""
        single = {"observation_space": "single_observation_space",
                  "action_space": "single_action_space"}  # fmt: skip
        return [getattr(self.env, single.get(attr_name, attr_name))] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        """Set an attribute of the vector environment, which every lane shares: all lanes
        or none."""
        self._all(indices, "set_attr")
        setattr(self.env, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs):
        """Call a method of the vector environment (all lanes at once), once; its result
        is repeated for every lane."""
        self._all(indices, "env_method")
        result = getattr(self.env, method_name)(*method_args, **method_kwargs)
        return [result] * self.num_envs

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices=None) -> list[bool]:
        """No lane is wrapped (use ``VecMonitor`` on the whole)."""
        return [False] * len(self._indices(indices))

    def _indices(self, indices) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else list(indices)

    def _all(self, indices, name: str) -> None:
        if sorted(self._indices(indices)) != list(range(self.num_envs)):
            raise ValueError(f"{name}: the lanes share one vector environment: all or none")


def _lane(info: dict[str, Any], lane: int) -> dict[str, Any]:
    """One lane's info, as ``ArmEnv`` gives it (``steps`` a Python int)."""
    out = {key: info[key][lane] for key in _INFO_KEYS}
    out["steps"] = int(out["steps"])
    return out


def _lanes(info: dict[str, Any], count: int) -> list[dict[str, Any]]:
    return [_lane(info, lane) for lane in range(count)]


def make_vec_env(
    n_envs: int = 1,
    seed: int | None = None,
    monitor: bool = True,
    **env_kwargs: Any,
) -> VecEnv:
    """An SB3 VecEnv of ``n_envs`` lanes of the reaching task.

    Parameters
    ----------
    n_envs
        Lanes, stepped together.
    seed
        Lane ``i`` is seeded with ``seed + i`` at the first reset (SB3's ``VecEnv.seed``).
    monitor
        Wrap in SB3's ``VecMonitor``, so that training logs episode returns and lengths
        (as ``stable_baselines3.common.env_util.make_vec_env`` wraps each env in
        ``Monitor``).
    env_kwargs
        ``scene``, ``control``, ``max_torque``, ``threads`` and ``render_mode`` of
        :class:`ArmVecEnv`.
    """
    env: VecEnv = ArmVecEnv(n_envs, **env_kwargs)
    if seed is not None:
        env.seed(seed)
    return VecMonitor(env) if monitor else env
