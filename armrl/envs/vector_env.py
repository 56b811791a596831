"""The native Gymnasium vector environment of the reaching task: :class:`ArmVectorEnv`."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from armrl.envs.info import lane_info
from armrl.envs.render import RENDER_MODES, EnvFrames, render_fps
from armrl.envs.spaces import action_scale, action_space, observation_space, physical
from armrl.model.scene import Scene, load_scene
from armrl.sim import BatchSim, StartSampler, StepResult

MODES = (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP)


class ArmVectorEnv(VectorEnv):
    """``num_envs`` lanes of :class:`~armrl.envs.ArmEnv` on one :class:`~armrl.sim.BatchSim`.

    The task, spaces, rewards and events are :class:`~armrl.envs.ArmEnv`'s; a step of all
    lanes is one call of the batched simulator (its compiled kernel on the numba backend),
    with Python touching only the lanes whose trial ended.  Registered as the vector entry
    point of every id of ``armrl.ENV_IDS`` (``armrl/TwoLinkReach-v0``, ...), so that
    ``gymnasium.make_vec("armrl/TwoLinkReach-v0", num_envs=N, control=...)`` builds it.

    Autoreset
    ---------
    ``autoreset_mode`` is declared in ``metadata`` (Gymnasium's ``CartPoleVectorEnv``
    does the same).  With ``NEXT_STEP`` (the default, Gymnasium's) the step after a lane's
    trial ended restarts the lane: it returns the new start with reward 0 and neither
    flag, and ignores that lane's action.  With ``SAME_STEP`` a lane whose trial ends is
    restarted within the step; ``info["final_obs"]`` (an object array ``(B,)`` of ``(2n,)``
    observations, None for the other lanes) and ``info["final_info"]`` hold what its step
    ended in, masked by ``info["_final_obs"]``, as Gymnasium's ``SyncVectorEnv`` gives them.
    SB3's VecEnv (:func:`armrl.sb3.make_vec_env`) uses the latter.

    Seeding
    -------
    ``reset(seed=s)`` seeds lane ``i`` with ``s + i`` (a list gives each lane its own seed,
    None keeping its generator), as ``SyncVectorEnv`` does: lane ``i`` then follows the
    same trials as an ``ArmEnv`` reset with seed ``s + i`` and given the same actions.
    ``options={"reset_mask": m}`` restarts only the lanes where ``m`` is true;
    ``options={"q": (B, n)}`` starts from given angles.

    Info
    ----
    Per lane, as ``SyncVectorEnv`` of ``ArmEnv`` gives it: ``event`` (an array of event
    names, None where a trial goes on), ``hit``, ``end_effector`` ``(B, 2)`` and
    ``steps``, each with its mask ``_event``, ``_hit``, ... (all true).

    Parameters
    ----------
    num_envs
        Lanes ``B``.
    scene, control, max_torque
        As :class:`~armrl.envs.ArmEnv`'s.
    autoreset_mode
        ``AutoresetMode.NEXT_STEP`` (default) or ``AutoresetMode.SAME_STEP`` (or their
        values, ``"NextStep"`` and ``"SameStep"``).
    render_mode
        ``None``, or ``"rgb_array"``: :meth:`render` returns a picture of every lane, as
        ``SyncVectorEnv`` of ``ArmEnv`` does (and Gymnasium's ``CartPoleVectorEnv``).
    threads
        Threads the lanes are split over (0: every core; :class:`~armrl.sim.BatchSim`).
    """

    metadata = {"render_modes": RENDER_MODES, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        scene: Scene | str | os.PathLike | None = None,
        control: str = "torque",
        max_torque: float | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
        threads: int = 0,
    ) -> None:
        mode = AutoresetMode(autoreset_mode)
        if mode not in MODES:
            raise ValueError(f"autoreset_mode must be one of {[m.value for m in MODES]}")
        self.scene = scene if isinstance(scene, Scene) else load_scene(scene)
        self._frames = EnvFrames(self.scene, render_mode)
        self.metadata = {**self.metadata, "autoreset_mode": mode,
                         "render_fps": render_fps(self.scene)}  # fmt: skip
        self.num_envs, self.control, self.render_mode = num_envs, control, render_mode
        self.sim = BatchSim(self.scene, batch=num_envs, mode=control, threads=threads)
        self.action_scale = action_scale(self.scene, control, max_torque)
        self.single_observation_space = observation_space(self.scene)
        self.single_action_space = action_space(self.scene.arm.n_joints)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._low = self.single_observation_space.low
        self._high = self.single_observation_space.high
        self._done = np.zeros(num_envs, dtype=bool)
        self._starts: StartSampler | None = None

    def _obs(self) -> np.ndarray:
        # a lane stopped at a limit or in contact lies a hair outside its bounds
        return np.clip(self.sim.observation(), self._low, self._high)

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Restart every lane (or those of ``options["reset_mask"]``) at a random start.

        As ``SyncVectorEnv``: ``seed=s`` reseeds lane ``i`` with ``s + i``; a list gives
        lane ``i`` its entry, where None keeps the lane's generator; only the restarted
        lanes are reseeded.  The info's masks are the restarted lanes.
        """
        b = self.num_envs
        options = options or {}
        mask = options.get("reset_mask")
        if mask is None:
            mask = np.ones(b, dtype=bool)
        elif not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (b,)):
            raise ValueError(f"reset_mask must be a bool array of shape {(b,)}, got {mask!r}")
        elif not mask.any():
            raise ValueError("reset_mask: no lane to restart")
        if isinstance(seed, int):
            super().reset(seed=seed)
            seeds = [seed + i for i in range(b)]
        else:
            seeds = [None] * b if seed is None else list(seed)
        if len(seeds) != b:
            raise ValueError(f"seed: need {b} seeds, got {len(seeds)}")
        if self._starts is None:  # the first reset: every lane gets a generator
            rngs = [seeding.np_random(s if mask[i] else None)[0] for i, s in enumerate(seeds)]
            self._starts = StartSampler(self.sim, rngs)
        else:
            for lane in np.flatnonzero(mask):
                if seeds[lane] is not None:
                    self._starts.reseed(lane, seeding.np_random(seeds[lane])[0])
        lanes = np.flatnonzero(mask)
        if "q" in options:
            q = np.asarray(options["q"], dtype=float).reshape(b, -1)
            self.sim.set_state(lanes, q[lanes])
        else:
            self._starts.reset(lanes)
        self._done[lanes] = False
        infos = self._infos(None, mask)
        return self._obs(), infos

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One control step of every lane: ``actions`` ``(B, n)``, normalised."""
        if self._starts is None:
            raise RuntimeError("step: call reset() first")
        if self.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP:
            restart = np.flatnonzero(self._done)
            if restart.size:  # their actions are ignored, as SyncVectorEnv ignores them
                actions = np.array(actions, dtype=float)
                actions[restart] = 0.0
            actions = physical(actions, self.action_scale)
            result = self.sim.step(actions, ~self._done if restart.size else None)
            self._starts.reset(restart)
            self._done = result.terminated | result.truncated
            return (self._obs(), result.reward, result.terminated, result.truncated,
                    self._infos(result))  # fmt: skip
        result = self.sim.step(physical(actions, self.action_scale))
        done = result.terminated | result.truncated
        infos = self._infos(result)
        if done.any():  # as SyncVectorEnv: the step's obs and info under final_, then a restart
            obs = self._obs()
            final_obs = np.full(self.num_envs, None, dtype=object)
            final_info: dict[str, Any] = {}
            for key, value in infos.items():
                if not key.startswith("_"):
                    keep = done.reshape(-1, *([1] * (value.ndim - 1)))
                    final_info[key] = np.where(keep, value, None if value.dtype == object else 0)
                    final_info[f"_{key}"] = done
            lanes = np.flatnonzero(done)
            for lane in lanes:  # the lanes whose trial ended: one in about ten per step
                final_obs[lane] = obs[lane]
            self._starts.reset(lanes)
            infos = self._infos(None)
            infos.update(final_obs=final_obs, _final_obs=done, final_info=final_info,
                         _final_info=done)  # fmt: skip
        return self._obs(), result.reward, result.terminated, result.truncated, infos

    def _infos(self, result: StepResult | None, mask: np.ndarray | None = None) -> dict:
        """:func:`~armrl.envs.info.lane_info` with its masks; with ``mask`` (a reset of
        some lanes) the other lanes' entries are empty, as ``SyncVectorEnv`` leaves them."""
        info = lane_info(self.scene, self.sim, result)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
        elif not mask.all():
            info["end_effector"][~mask] = 0.0
            info["steps"][~mask] = 0
        return {**info, **{f"_{key}": mask for key in info}}

    def render(self) -> tuple[np.ndarray, ...] | None:
        """With ``render_mode="rgb_array"``, every lane's arm as it is now: ``B`` frames
        ``(480, 480, 3)`` ``uint8`` (about 2 ms each).  Without a render mode, ``None``
        and Gymnasium's warning.  Before the first :meth:`reset`, ``RuntimeError``, as
        :meth:`step`."""
        if self._starts is None:
            raise RuntimeError("render: call reset() first")
        frames = self._frames(self.sim.q, self.sim.steps)
        return None if frames is None else tuple(frames)

    def close(self, **kwargs: Any) -> None:
        """Release the renderer's canvas, if :meth:`render` made one (the lanes live in
        this process)."""
        self._frames.close()
