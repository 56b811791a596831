"""The laws of the task, written once: every backend of the simulator calls these.

- :func:`pd_torque`: the PD controller of Eq. 7, for position commands;
- :func:`wrap_angle`: the angle of a joint without limits, kept in ``[-pi, pi)``;
- :func:`substep_event` and :func:`step_event`: the events of section 3, in the order
  they are checked (a blow-up, then a joint limit, then an obstacle after every substep;
  the destination, then the time-out at the end of the control step);
- :func:`reward`: the reinforcement schedule of section 3;
- :func:`tip_position`: the end effector from the planar frames.

They are small compiled functions, inlined into the compiled backend's step
(:mod:`armrl.sim.step`); the Pinocchio reference backend (:mod:`armrl.sim.batch`) calls
them through the batch kernels at the end of this module.  The cross-check against
PyBullet and MuJoCo (:mod:`armrl.tools.crosscheck`) keeps its own deliberately
independent copy of Eq. 7.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from armrl.jit import kernel
from armrl.sim.events import BLOWUP, COLLISION, GOAL, JOINT_LIMIT, NONE, TIMEOUT

TWO_PI = 2.0 * np.pi


class RewardLaw(NamedTuple):
    """The constants of section 3's schedule (the scene's ``[reward]`` table)."""

    goal: float  # r at the destination ...
    goal_slow: float  # ... plus this times exp(-sum |dtheta|)
    collision_gain: float  # r = -gain * |dtheta| of the link involved ...
    collision_floor: float  # ... never below this; a blow-up gets it too
    speed_limit: float  # rad/s: beyond it ...
    speed_penalty: float  # ... r = this


def reward_law(config) -> RewardLaw:
    """The :class:`RewardLaw` of a scene's ``[reward]`` table (a ``RewardConfig``)."""
    return RewardLaw(
        float(config.goal),
        float(config.goal_slow),
        float(config.collision_gain),
        float(config.collision_floor),
        float(config.speed_limit),
        float(config.speed_penalty),
    )


@kernel(inline="always")
def wrap_angle(x):  # pragma: no cover
    """``x`` in ``[-pi, pi)``: the angle of a joint without limits (``continuous``).

    Rounding can put ``x - 2 pi floor(...)`` one ulp below ``-pi`` (for ``x`` just below
    ``pi``), which would be past the joint's range: it is clamped to ``-pi``."""
    y = x - TWO_PI * np.floor((x + np.pi) / TWO_PI)
    return max(y, -np.pi)


@kernel(inline="always")
def pd_torque(k1, k2, target, q, dq, effort, wrap):  # pragma: no cover
    """Eq. 7, ``tau = k1 * (target - theta) - k2 * dtheta``, clipped to ``+-effort``.

    The set point ``target = theta_t + dtheta`` is held over the control period, so at its
    first substep this is exactly the paper's ``tau = k1 * dtheta - k2 * dtheta_dot``.  For
    a joint without limits (``wrap``), whose angle is kept in ``[-pi, pi)``, the error
    ``target - theta`` is taken the short way round (:func:`wrap_angle`).
    """
    e = target - q
    if wrap:
        e = wrap_angle(e)
    t = k1 * e - k2 * dq
    return min(max(t, -effort), effort)


@kernel(inline="always")
def substep_event(q, dq, lower, upper, max_speed):  # pragma: no cover
    """``(event, joint)`` after a substep, before the obstacles are checked: ``BLOWUP`` if a
    joint speed exceeds ``max_speed`` or is not finite (joint -1), else ``JOINT_LIMIT`` and
    the first joint past its limits, else ``(NONE, -1)``: then the obstacles come."""
    for j in range(q.shape[0]):
        if not abs(dq[j]) <= max_speed:
            return BLOWUP, -1
    for j in range(q.shape[0]):
        if q[j] < lower[j] or q[j] > upper[j]:
            return JOINT_LIMIT, j
    return NONE, -1


@kernel(inline="always")
def step_event(event, reached, steps, max_steps):  # pragma: no cover
    """``(event, terminated, truncated)`` at the end of a control step: an event of the
    substeps stands, else the destination ``reached``, else ``TIMEOUT`` after
    ``max_steps`` steps of the trial (which truncates it rather than terminating it)."""
    if event == NONE and reached:
        event = GOAL
    terminated = event != NONE
    truncated = False
    if event == NONE and steps >= max_steps:
        event = TIMEOUT
        truncated = True
    return event, terminated, truncated


@kernel(inline="always")
def reward(law, event, dq, hit_joint):  # pragma: no cover
    """The reinforcement of section 3 for one lane, from the step's ``event`` and the joint
    velocities ``dq`` ``(n,)`` at the moment of the event (the end of the step otherwise).

    1. Destination reached: ``r = 0.5 + 0.5 * exp(-(|dtheta_1| + |dtheta_2| + ...))``.
    2. Collision with an obstacle or a joint limit: ``r = -0.025 * |dtheta_i|`` of the link
       ``i`` involved (``hit_joint``), but never below ``-0.30``.  A blow-up gets ``-0.30``.
    3. Otherwise, if any ``|dtheta_i| > 10`` rad/s: ``r = -0.05``; else ``r = 0``.
    """
    top = 0.0
    total = 0.0
    for j in range(dq.shape[0]):
        a = abs(dq[j])
        total += a
        if a > top:
            top = a
    r = law.speed_penalty if top > law.speed_limit else 0.0
    if event == GOAL:
        r = law.goal + law.goal_slow * np.exp(-total)
    elif event == COLLISION or event == JOINT_LIMIT:
        r = max(-law.collision_gain * abs(dq[max(hit_joint, 0)]), law.collision_floor)
    elif event == BLOWUP:
        r = law.collision_floor
    return r


@kernel(inline="always")
def tip_position(fr, joint, x, y):  # pragma: no cover
    """World ``(x, y)`` of the end effector, the point ``(x, y)`` of body ``joint``, from
    the planar frames ``fr`` ``(n, 5)`` (``cos phi, sin phi, x, y, phi`` of each joint)."""
    c = fr[joint, 0]
    s = fr[joint, 1]
    return fr[joint, 2] + c * x - s * y, fr[joint, 3] + s * x + c * y


# -- the laws over a batch, for the reference backend -------------------------------------------
@kernel
def pd_torques(k1, k2, target, q, dq, effort, wrap, out):  # pragma: no cover
    """:func:`pd_torque` of every joint of a batch: ``out`` ``(B, n)``."""
    for b in range(q.shape[0]):
        for j in range(q.shape[1]):
            out[b, j] = pd_torque(k1, k2, target[b, j], q[b, j], dq[b, j], effort[j], wrap[j])


@kernel
def wrap_angles(q, wrap):  # pragma: no cover
    """:func:`wrap_angle` of the joints ``wrap`` ``(n,)`` of every lane of ``q`` ``(B, n)``,
    in place."""
    for b in range(q.shape[0]):
        for j in range(q.shape[1]):
            if wrap[j]:
                q[b, j] = wrap_angle(q[b, j])


@kernel
def substep_events(q, dq, alive, lower, upper, max_speed, event, hit_joint):  # pragma: no cover
    """:func:`substep_event` of every alive lane: ``event`` and ``hit_joint`` ``(B,)``."""
    for b in range(q.shape[0]):
        event[b] = NONE
        if alive[b]:
            event[b], joint = substep_event(q[b], dq[b], lower, upper, max_speed)
            if joint >= 0:
                hit_joint[b] = joint


@kernel
def step_events(event, reached, steps, max_steps, terminated, truncated):  # pragma: no cover
    """:func:`step_event` of every lane, in place on ``event`` ``(B,)``."""
    for b in range(event.shape[0]):
        event[b], terminated[b], truncated[b] = step_event(
            event[b], reached[b], steps[b], max_steps
        )


@kernel
def rewards(law, event, dq, hit_joint, out):  # pragma: no cover
    """:func:`reward` of every lane: ``out`` ``(B,)``."""
    for b in range(event.shape[0]):
        out[b] = reward(law, event[b], dq[b], hit_joint[b])
