"""The Gymnasium interface's spaces: normalised actions and the observation's real bounds.

Actions are ``[-1, 1]`` per joint in both control modes, as deep learners expect: an action
of 1 is :func:`action_scale` of the joint, a torque (Nm) or a position change (rad).  The
learners of the paper (:mod:`armrl.learn`) step :class:`~armrl.sim.BatchSim` in physical
units and are not concerned.

The torque of a full action, unless the scene sets ``env.max_torque``, is taken from the
arm by :func:`default_max_torque`: a full torque held for one control period from rest
takes no joint past half the blow-up speed ``sim.max_speed``, in a sample of 2000
configurations.  The
URDF's effort limits (100 Nm on the paper's 0.5 kg links) are far above that: uniform
random actions over them end about 30 % of the paper arm's trials in blow-ups, so that a
deep learner's first exploration never reaches the obstacles (docs/baselines.md).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from gymnasium import spaces

from armrl.jit import kernel
from armrl.model.scene import Scene

SAMPLES = 2000  # configurations over which default_max_torque takes its worst case


def default_max_torque(scene: Scene, samples: int = SAMPLES) -> float:
    """The torque (Nm) of a full action when the scene sets no ``env.max_torque``
    (:func:`worst_case_torque`), computed once for each arm's dynamics and remembered, so
    that building an env is cheap."""
    key = dynamics_key(scene, samples)
    if key not in _TORQUES:
        _TORQUES[key] = worst_case_torque(scene, samples)
    return _TORQUES[key]


_TORQUES: dict[bytes, float] = {}


def dynamics_key(scene: Scene, samples: int) -> bytes:
    """What :func:`worst_case_torque` depends on, as bytes: the model's joints, inertias,
    placements, gravity and limits, the blow-up speed, the control period and ``samples``."""
    arm, model = scene.arm, scene.arm.model
    parts = [np.asarray(inertia.toDynamicParameters()) for inertia in model.inertias]
    parts += [placement.homogeneous for placement in model.jointPlacements]
    parts += [model.gravity.linear, arm.lower, arm.upper]
    numbers = [scene.config.sim.max_speed, scene.control_period, samples]
    joints = ",".join(joint.shortname() for joint in model.joints)
    return b"".join(np.ascontiguousarray(p, float).tobytes() for p in [*parts, numbers]) + (
        joints.encode()
    )


def worst_case_torque(scene: Scene, samples: int = SAMPLES) -> float:
    """The torque (Nm) of a full action when the scene sets no ``env.max_torque``, computed.

    ``max(max_speed / (2 * T * G) - hold, hold)``, with ``T`` the control period, ``G``
    the largest row sum ``max_i sum_j |M^-1(q)_ij|`` of the inverse joint-space inertia and
    ``hold`` the largest gravity torque ``|g_j(q)|``, both over ``samples`` configurations
    drawn uniformly within the joint limits (seed 0).  So the same torque on every joint,
    held from rest for one control step, changes no joint speed by more than
    ``sim.max_speed / 2`` with gravity acting too, in the configurations sampled: 7.0 Nm
    for the paper's arm, 4.1 Nm for scenes/four_link.toml (both in a horizontal plane).
    Where gravity in the arm's plane takes more than half of that, the torque is the
    holding torque instead, and the bound does not hold.
    """
    arm, cfg = scene.arm, scene.config.sim
    rng = np.random.default_rng(0)
    model, data = arm.model, arm.model.createData()
    gain, hold = 0.0, 0.0
    for q in rng.uniform(arm.lower, arm.upper, size=(samples, arm.n_joints)):
        inverse = pin.computeMinverse(model, data, q)
        inverse = np.triu(inverse) + np.triu(inverse, 1).T  # Pinocchio fills the upper half
        gain = max(gain, float(np.abs(inverse).sum(axis=1).max()))
        hold = max(hold, float(np.abs(pin.computeGeneralizedGravity(model, data, q)).max()))
    return max(cfg.max_speed / (2.0 * scene.control_period * gain) - hold, hold)


def action_scale(scene: Scene, control: str, max_torque: float | None = None) -> np.ndarray:
    """What an action of 1 means for each joint, ``(n,)``: with ``control="torque"`` the
    torque (Nm) ``max_torque`` (default the scene's ``env.max_torque``, else
    :func:`default_max_torque`), within each joint's effort limit; with ``"position"`` the
    position change ``sim.max_position_change`` (rad)."""
    arm, n = scene.arm, scene.arm.n_joints
    if control == "position":
        return np.full(n, scene.config.sim.max_position_change)
    if control != "torque":
        raise ValueError(f"control must be 'torque' or 'position', got {control!r}")
    if max_torque is None:
        max_torque = scene.config.env.max_torque or default_max_torque(scene)
    if not max_torque > 0:
        raise ValueError(f"max_torque must be > 0, got {max_torque}")
    return np.minimum(arm.effort, max_torque)


def physical(action, scale: np.ndarray) -> np.ndarray:
    """The normalised ``action`` ``(B, n)`` (clipped to ``[-1, 1]``) in Nm or rad: times
    ``scale`` ``(n,)``, in a new array.

    Raises
    ------
    ValueError
        If it holds NaN or infinity (which clipping would hide).
    """
    action = np.asarray(action, dtype=float)
    out = np.empty(action.shape)
    scale_actions(action, scale, out)
    return out


@kernel
def scale_actions(action, scale, out):  # pragma: no cover
    """:func:`physical` into ``out`` ``(B, n)``: one compiled call, where numpy's finite
    check, clip and product took a sixth of a single environment's step."""
    for b in range(action.shape[0]):
        for j in range(action.shape[1]):
            x = action[b, j]
            if not np.isfinite(x):
                raise ValueError("action contains NaN or infinity")
            out[b, j] = min(max(x, -1.0), 1.0) * scale[j]


def action_space(n: int) -> spaces.Box:
    """``Box(-1, 1, (n,), float32)``: an action of 1 is :func:`action_scale`."""
    return spaces.Box(-1.0, 1.0, shape=(n,), dtype=np.float32)


def observation_space(scene: Scene) -> spaces.Box:
    """The paper's state ``[theta_1, dtheta_1, ...]`` within its real bounds: the joint
    limits (``[-pi, pi]`` for a joint without limits) and ``+-sim.max_speed``, past which a
    trial ends as a blow-up."""
    arm, vmax = scene.arm, np.full(scene.arm.n_joints, scene.config.sim.max_speed)
    low = np.stack([arm.lower, -vmax], axis=1).ravel()
    high = np.stack([arm.upper, vmax], axis=1).ravel()
    return spaces.Box(low, high, dtype=np.float64)
