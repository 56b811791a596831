"""The Gymnasium environment of the reaching task: :class:`ArmEnv`."""

from __future__ import annotations

import os
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from armrl.model.scene import Scene, load_scene
from armrl.sim import EVENT_NAMES, BatchSim, sample_starts


class ArmEnv(gym.Env):
    """A planar arm that must reach a destination without touching obstacles or joint limits.

    The task of Tham & Prager (1993), section 3, on any planar serial arm that
    :func:`armrl.load_arm` accepts.  The dynamics are Pinocchio's ABA, collisions
    are checked with FCL at every integration substep (see :mod:`armrl.sim.batch`).

    Observation
    -----------
    ``Box(2n)``: the paper's state ``x = [theta_1, dtheta_1, ..., theta_n, dtheta_n]``,
    angles in rad within the joint limits, velocities in rad/s within
    ``+-sim.max_speed``.

    Action
    ------
    ``Box(n)``.  With ``control="torque"`` the joint torques in Nm, bounded by the
    URDF's effort limits; with ``control="position"`` the position change
    ``dtheta`` (rad) that the PD controller of Eq. 7 tracks over the control period,
    bounded by ``sim.max_position_change``.  Actions outside the box are clipped;
    NaN or infinite actions raise ``ValueError``.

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
    of obstacles and away from the destination, at rest.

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
    render_mode
        Only ``None`` is supported here; :mod:`armrl.viz` streams training to a browser.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        scene: Scene | str | os.PathLike | None = None,
        control: str = "torque",
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r} is not supported")
        self.scene = scene if isinstance(scene, Scene) else load_scene(scene)
        self.control = control
        self.sim = BatchSim(self.scene, batch=1, mode=control)
        arm, cfg = self.scene.arm, self.scene.config.sim
        vmax = np.full(arm.n_joints, cfg.max_speed)
        low = np.stack([arm.lower, -vmax], axis=1).ravel()
        high = np.stack([arm.upper, vmax], axis=1).ravel()
        self.observation_space = spaces.Box(low, high, dtype=np.float64)
        bound = (
            arm.effort if control == "torque" else np.full(arm.n_joints, cfg.max_position_change)
        )
        self.action_space = spaces.Box(-bound, bound, dtype=np.float64)

    def _obs(self) -> np.ndarray:
        obs = self.sim.observation()[0]
        # a lane stopped at a limit or in contact lies a hair outside its bounds
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a trial at a random collision-free configuration at rest.

        ``options={"q": angles}`` starts from the given configuration instead.
        """
        super().reset(seed=seed)
        if options and "q" in options:
            q = np.asarray(options["q"], dtype=float).reshape(1, -1)
        else:
            q = sample_starts(self.sim, self.np_random, 1)
        self.sim.set_state(np.array([0]), q)
        return self._obs(), self._info(None, -1, -1)

    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One control step (``sim.substeps`` integration steps)."""
        result = self.sim.step(np.asarray(action, dtype=float).reshape(1, -1))
        info = self._info(EVENT_NAMES[result.event[0]], result.hit_joint[0], result.hit_obstacle[0])
        return (
            self._obs(),
            float(result.reward[0]),
            bool(result.terminated[0]),
            bool(result.truncated[0]),
            info,
        )

    def _info(self, event: str | None, joint: int, obstacle: int) -> dict[str, Any]:
        hit = None
        if event == "collision":
            hit = self.scene.obstacles[obstacle].name
        elif event == "joint_limit":
            hit = self.scene.arm.joint_names[joint]
        return {
            "event": event,
            "hit": hit,
            "end_effector": self.sim.end_effector()[0],
            "steps": int(self.sim.steps[0]),
        }
