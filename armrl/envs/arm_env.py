"""The Gymnasium environment of the reaching task: :class:`ArmEnv`."""

from __future__ import annotations

import os
from typing import Any

import gymnasium as gym
import numpy as np

from armrl.envs.info import event_hit
from armrl.envs.render import RENDER_MODES, EnvFrames, render_fps
from armrl.envs.spaces import action_scale, action_space, observation_space, physical
from armrl.model.scene import Scene, load_scene
from armrl.sim import BatchSim, StartSampler, StepResult

LANE = np.array([0])


class ArmEnv(gym.Env):
    """A planar arm that must reach a destination without touching obstacles or joint limits.

    The task of Tham & Prager (1993), section 3, on any planar serial arm that
    :func:`armrl.load_arm` accepts, simulated by :class:`~armrl.sim.BatchSim` (the
    compiled planar backend, held against Pinocchio's ABA and coal's collision checks,
    which it falls back to for an arm it cannot model), with the collision checks at
    every integration substep.

    Observation
    -----------
    ``Box(2n)``: the paper's state ``x = [theta_1, dtheta_1, ..., theta_n, dtheta_n]``,
    angles in rad within the joint limits, velocities in rad/s within
    ``+-sim.max_speed`` (past which a trial ends as a blow-up).

    Action
    ------
    ``Box(-1, 1, (n,), float32)``, normalised: an action of 1 is :attr:`action_scale`.
    With ``control="torque"`` that is ``max_torque`` Nm on every joint (the scene's
    ``env.max_torque``, else :func:`armrl.envs.spaces.default_max_torque` of the arm:
    7.0 Nm on the paper's arm), within the URDF's effort limits; with
    ``control="position"`` the position change ``sim.max_position_change`` (1 rad) that
    the PD controller of Eq. 7 tracks over the control period.  Actions outside the box
    are clipped; NaN or infinite actions raise ``ValueError``.

    Reward (section 3)
    ------------------
    * destination reached: ``0.5 + 0.5 * exp(-(|dtheta_1| + ... + |dtheta_n|))``, terminates;
    * collision with an obstacle or joint limit: ``-0.025 * |dtheta_i|`` of the link
      involved, never below ``-0.30``, terminates;
    * otherwise ``-0.05`` if any ``|dtheta_i| > 10`` rad/s, else ``0``.

    A trial is truncated after ``sim.max_steps`` (100) control steps.

    Starting state
    --------------
    Uniformly random angles within the joint limits (less ``sim.start_margin``), free
    of obstacles and away from the destination, at rest, drawn by
    :class:`~armrl.sim.StartSampler` from the environment's generator: lane ``i`` of
    :class:`~armrl.envs.ArmVectorEnv` seeded with ``seed`` follows the same trials as an
    ``ArmEnv`` seeded with ``seed + i`` given the same actions.

    Info
    ----
    ``event`` (``"goal"``, ``"collision"``, ``"joint_limit"``, ``"timeout"``,
    ``"blowup"`` or ``None``), ``hit`` (the obstacle's name, the joint's name for a
    limit, else ``None``), ``end_effector`` ``(2,)`` and ``steps``.

    Parameters
    ----------
    scene
        A :class:`~armrl.model.scene.Scene`, a scene file, or ``None`` for the packaged
        ``scenes/paper.toml``.
    control
        ``"torque"`` or ``"position"``.
    max_torque
        Torque (Nm) of an action of 1 (default: the scene's, else the arm's,
        :func:`~armrl.envs.spaces.action_scale`).  ``max_torque=float("inf")`` gives the
        URDF's whole effort range.
    render_mode
        ``None``, or ``"rgb_array"``: :meth:`render` returns a picture of the arm in its
        scene (:class:`~armrl.envs.render.FrameRenderer`), as Gymnasium's ``RecordVideo``
        wants; ``metadata["render_fps"]`` is one frame a control step (20 for the paper's
        scene).  ``armrl train --view`` streams training to a browser.
    """

    metadata = {"render_modes": RENDER_MODES}

    def __init__(
        self,
        scene: Scene | str | os.PathLike | None = None,
        control: str = "torque",
        max_torque: float | None = None,
        render_mode: str | None = None,
    ) -> None:
        self.scene = scene if isinstance(scene, Scene) else load_scene(scene)
        self._frames = EnvFrames(self.scene, render_mode)
        self.control, self.render_mode = control, render_mode
        self.metadata = {**self.metadata, "render_fps": render_fps(self.scene)}
        self.sim = BatchSim(self.scene, batch=1, mode=control)
        self.action_scale = action_scale(self.scene, control, max_torque)
        self.observation_space = observation_space(self.scene)
        self.action_space = action_space(self.scene.arm.n_joints)
        self._starts: StartSampler | None = None

    def _obs(self) -> np.ndarray:
        obs = np.empty(2 * self.sim.n)
        obs[0::2], obs[1::2] = self.sim.q[0], self.sim.dq[0]  # BatchSim.observation's layout
        # a lane stopped at a limit or in contact lies a hair outside its bounds; clipped by
        # the two ufuncs, which cost a step a third of np.clip's wrapper
        np.maximum(obs, self.observation_space.low, out=obs)
        return np.minimum(obs, self.observation_space.high, out=obs)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a trial at a random collision-free configuration at rest.

        ``options={"q": angles}`` starts from the given configuration instead.
        """
        super().reset(seed=seed)
        if seed is not None or self._starts is None:
            self._starts = StartSampler(self.sim, [self.np_random])
        if options and "q" in options:
            self.sim.set_state(LANE, np.asarray(options["q"], dtype=float).reshape(1, -1))
        else:
            self._starts.reset(LANE)
        return self._obs(), self._info(None)

    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One control step (``sim.substeps`` integration steps) of the normalised
        ``action``."""
        action = physical(np.asarray(action).reshape(1, -1), self.action_scale)
        result = self.sim.step(action)
        return (
            self._obs(),
            float(result.reward[0]),
            bool(result.terminated[0]),
            bool(result.truncated[0]),
            self._info(result),
        )

    def _info(self, result: StepResult | None) -> dict[str, Any]:
        event, hit = None, None
        if result is not None:
            event, hit = event_hit(self.scene, int(result.event[0]), int(result.hit_joint[0]),
                                   int(result.hit_obstacle[0]))  # fmt: skip
        tip = self.sim.tip()[0]
        return {"event": event, "hit": hit, "end_effector": tip, "steps": int(self.sim.steps[0])}

    def render(self) -> np.ndarray | None:
        """With ``render_mode="rgb_array"``, the arm as it is now: ``(480, 480, 3)``
        ``uint8``.  Without a render mode, ``None`` and Gymnasium's warning."""
        frames = self._frames(self.sim.q, self.sim.steps)
        return None if frames is None else frames[0]

    def close(self) -> None:
        """Release the renderer's canvas, if :meth:`render` made one."""
        self._frames.close()
