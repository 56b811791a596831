"""The compiled control step: the ``numba`` backend of :class:`armrl.sim.batch.BatchSim`.

The control step
----------------
:func:`control_step` runs a whole control step of a batch, lane by lane, with
exactly the semantics of :meth:`armrl.sim.batch.BatchSim.step` on the Pinocchio path
(actions checked for NaN and clipped to the actuator bounds, substeps of
semi-implicit Euler, the PD law evaluated every substep in position mode, torques
clipped to the effort limits, then at every substep the blow-up, joint-limit and
obstacle checks in that order, lanes frozen at the event, the goal checked at the
end, timeout, and the reward of :func:`armrl.sim.laws.reward`).  The first touching
pair is the first in the order of :attr:`armrl.model.collision.CollisionChecker.pairs`
(cylinders x obstacles).  Its body is :func:`step_lanes`, which the compiled
training loop of :mod:`armrl.train.fused` inlines as well; both are compiled
without numba's reference counting (``_nrt=False``), whose atomic operations on
the arrays passed between the inlined helpers otherwise took about a third of
the time, and take their scratch arrays (:func:`workspace`) from the caller.
Their inputs are named tuples (:class:`SimArrays`, :class:`StepArrays`,
:class:`Workspace`, :class:`StepOutputs`), so that no array can be passed in the
wrong place.  :func:`control_step`, called from Python at every control step, takes
them as plain tuples (:func:`plain`) and names them again inside: numba's dispatcher
types a named-tuple argument field by field, names included, at every call: about 8 us
of the 15 us of a one-lane control step, more than the step's own work.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from armrl.jit import kernel
from armrl.sim import laws
from armrl.sim.events import BLOWUP, COLLISION, JOINT_LIMIT, NONE
from armrl.sim.kernels import C_JOINT, aba_lane, first_contact_lane, frames_lane
from armrl.sim.laws import RewardLaw


class StepParams(NamedTuple):
    """The scalars of a control step (from the scene and the planar model)."""

    dt: float  # s: the integration time step
    substeps: int  # integration steps per control step
    max_speed: float  # rad/s: a faster joint is a blow-up
    position: bool  # position commands through Eq. 7 (else torques)
    k1: float  # Eq. 7's gains
    k2: float
    gx: float  # in-plane gravity (m/s^2)
    gy: float
    goal_x: float  # the destination and its tolerance (m)
    goal_y: float
    tolerance: float
    max_steps: int  # control steps of a trial
    tip_joint: int  # the end effector: a point of this body ...
    tip_x: float  # ... in its planar frame
    tip_y: float
    wraps: bool  # whether any joint has no limits (StepArrays.wrap)
    reward: RewardLaw  # section 3's schedule; last, the one named tuple within (step_arrays)


class StepArrays(NamedTuple):
    """What :func:`step_lanes` needs besides the state and the actions."""

    bound: np.ndarray  # (n,): actions are clipped to +-bound
    params: StepParams
    body: np.ndarray  # (n, 8): the bodies (layout B_* of armrl.sim.kernels)
    lower: np.ndarray  # (n,): joint limits (rad)
    upper: np.ndarray
    effort: np.ndarray  # (n,): effort limits (Nm)
    wrap: np.ndarray  # (n,) bool: joints without limits, their angles kept in [-pi, pi)
    cyl: np.ndarray  # (m, 7): the collision cylinders (layout C_*)
    obs: np.ndarray  # (k, 9): the obstacles (layout O_*)


class SimArrays(NamedTuple):
    """A :class:`~armrl.sim.batch.BatchSim`'s state and step arrays, shared, not copied."""

    q: np.ndarray  # (B, n): joint angles
    dq: np.ndarray  # (B, n): joint velocities
    steps: np.ndarray  # (B,) int64: control steps of each lane's trial
    step: StepArrays


class Workspace(NamedTuple):
    """Scratch arrays of :func:`step_lanes` for an ``n``-joint arm (allocate once, reuse)."""

    xf: np.ndarray  # (n, 4): the ABA's joint transforms (see armrl.sim.kernels.aba_lane)
    cb: np.ndarray  # (n, 3): its velocity-product accelerations
    ia: np.ndarray  # (n, 3, 3): its articulated inertias
    pa: np.ndarray  # (n, 3): its bias forces
    uu: np.ndarray  # (n, 3)
    ud: np.ndarray  # (n, 2)
    tmp: np.ndarray  # (3, 3)
    fr: np.ndarray  # (n, 5): planar frames
    tau: np.ndarray  # (n,): torques
    ddq: np.ndarray  # (n,): accelerations
    target: np.ndarray  # (n,): the PD set point


class StepOutputs(NamedTuple):
    """What a control step returns, ``(B,)`` each: the fields of
    :class:`~armrl.sim.events.StepResult`."""

    reward: np.ndarray
    event: np.ndarray  # int64
    terminated: np.ndarray  # bool
    truncated: np.ndarray  # bool
    hit_joint: np.ndarray  # int64
    hit_obstacle: np.ndarray  # int64


def plain(value: tuple) -> tuple:
    """A named tuple of the kernels' inputs (:class:`StepArrays`, :class:`Workspace`,
    :class:`StepOutputs`) as nested plain tuples, which numba types at a fifth of the cost
    at each call; :func:`step_arrays` and the named tuples' constructors name them again."""
    return tuple(plain(x) if isinstance(x, tuple) else x for x in value)


@kernel(inline="always")
def step_arrays(t):  # pragma: no cover
    """The :class:`StepArrays` of its plain form ``t`` (:func:`plain`)."""
    p = t[1]
    return StepArrays(t[0], StepParams(*p[:-1], RewardLaw(*p[-1])), *t[2:])


def workspace(n: int) -> Workspace:
    """Fresh scratch arrays of :func:`step_lanes` for an ``n``-joint arm."""
    return Workspace(
        np.empty((n, 4)),
        np.empty((n, 3)),
        np.empty((n, 3, 3)),
        np.empty((n, 3)),
        np.empty((n, 3)),
        np.empty((n, 2)),
        np.empty((3, 3)),
        np.empty((n, 5)),
        np.empty(n),
        np.empty(n),
        np.empty(n),
    )


def step_outputs(lanes: int) -> StepOutputs:
    """Fresh :class:`StepOutputs` for ``lanes`` lanes."""
    return StepOutputs(
        np.zeros(lanes),
        np.zeros(lanes, dtype=np.int64),
        np.zeros(lanes, dtype=np.bool_),
        np.zeros(lanes, dtype=np.bool_),
        np.full(lanes, -1, dtype=np.int64),
        np.full(lanes, -1, dtype=np.int64),
    )


@kernel
def check_actions(action, active):  # pragma: no cover
    """Raise ``ValueError`` if an active lane's action (every lane's if ``active`` is
    None) holds NaN or infinity."""
    for b in range(action.shape[0]):
        if active is None or active[b]:
            for j in range(action.shape[1]):
                if not np.isfinite(action[b, j]):
                    raise ValueError("action contains NaN or infinity")


@kernel(inline="always")
def goal_offset(body, par, q, fr):  # pragma: no cover
    """The tip's offset ``(ex, ey)`` from the destination in the configuration ``q`` ``(n,)``
    (section 3's goal test reads its length); ``fr`` ``(n, 5)`` receives the frames."""
    frames_lane(body, q, fr)
    tx, ty = laws.tip_position(fr, par.tip_joint, par.tip_x, par.tip_y)
    return tx - par.goal_x, ty - par.goal_y


@kernel
def tip_positions(q, body, joint, x, y, fr, out):  # pragma: no cover
    """The end effector's world position (:func:`armrl.sim.laws.tip_position`, the point
    ``(x, y)`` of body ``joint``) of every lane: ``out`` ``(B, 2)`` from ``q`` ``(B, n)``;
    ``fr`` ``(n, 5)`` is scratch.  It takes those scalars, not a :class:`StepArrays`: numba
    takes some 4 us to type a named tuple at each call, a tenth of a single environment's
    step."""
    for b in range(q.shape[0]):
        frames_lane(body, q[b], fr)
        out[b, 0], out[b, 1] = laws.tip_position(fr, joint, x, y)


@kernel(inline="always")
def step_lanes(q, dq, steps, action, active, arrays, ws, out):  # pragma: no cover
    """One control step of the lanes where ``active`` is true (every lane if it is None), in
    place on ``q``, ``dq`` ``(B, n)`` and ``steps`` ``(B,)``; the other lanes are left alone.

    Exactly :meth:`armrl.sim.batch.BatchSim.step` (see the module docstring), with the
    laws of :mod:`armrl.sim.laws`: in position mode the target ``theta + action`` is held
    over the control period and Eq. 7 (:func:`~armrl.sim.laws.pd_torque`) is applied at
    every substep; the events come in :func:`~armrl.sim.laws.substep_event` and
    :func:`~armrl.sim.laws.step_event` order and the reward is section 3's
    (:func:`~armrl.sim.laws.reward`).  ``action`` ``(B, n)`` must be finite
    (:func:`check_actions`); it is clipped to ``[-bound, bound]`` in place.  ``arrays`` is
    a :class:`StepArrays`, ``ws`` a :class:`Workspace` and ``out`` a
    :class:`StepOutputs`, whose entries of the active lanes are written.
    """
    par, body, cyl, obs = arrays.params, arrays.body, arrays.cyl, arrays.obs
    bound, lower, upper, effort = arrays.bound, arrays.lower, arrays.upper, arrays.effort
    wrap = arrays.wrap
    fr, tau, ddq, target = ws.fr, ws.tau, ws.ddq, ws.target
    nb_lanes, n = q.shape
    dt = par.dt
    nobs = obs.shape[0]
    for b in range(nb_lanes):
        if active is not None and not active[b]:
            continue
        for j in range(n):  # np.clip, for finite values
            action[b, j] = min(max(action[b, j], -bound[j]), bound[j])
        qb = q[b]
        dqb = dq[b]
        ev = NONE
        out.hit_joint[b] = -1
        out.hit_obstacle[b] = -1
        if par.position:
            for j in range(n):
                target[j] = qb[j] + action[b, j]
        else:
            for j in range(n):
                tau[j] = action[b, j]
        for _ in range(par.substeps):
            if par.position:
                for j in range(n):
                    tau[j] = laws.pd_torque(
                        par.k1, par.k2, target[j], qb[j], dqb[j], effort[j], wrap[j]
                    )
            aba_lane(
                body, par.gx, par.gy, qb, dqb, tau, ddq,
                ws.xf, ws.cb, ws.ia, ws.pa, ws.uu, ws.ud, ws.tmp,
            )  # fmt: skip
            for j in range(n):
                dqb[j] += ddq[j] * dt
            for j in range(n):
                qb[j] += dt * dqb[j]
            if par.wraps:  # a branch per substep, not per joint: the loop above stays tight
                for j in range(n):
                    if wrap[j]:
                        qb[j] = laws.wrap_angle(qb[j])
            ev, joint = laws.substep_event(qb, dqb, lower, upper, par.max_speed)
            if ev == BLOWUP:  # keep NaN out of the state
                for j in range(n):
                    x = qb[j]
                    if x != x:
                        x = 0.0
                    qb[j] = min(max(x, lower[j]), upper[j])
                    dqb[j] = 0.0
                break
            if ev == JOINT_LIMIT:
                out.hit_joint[b] = joint
                break
            if nobs > 0:
                frames_lane(body, qb, fr)
                k = first_contact_lane(cyl, obs, fr)
                if k >= 0:
                    ev = COLLISION
                    out.hit_joint[b] = int(cyl[k // nobs, C_JOINT])
                    out.hit_obstacle[b] = k % nobs
                    break
        steps[b] += 1
        reached = False
        if ev == NONE:
            ex, ey = goal_offset(body, par, qb, fr)
            reached = np.sqrt(ex * ex + ey * ey) <= par.tolerance
        ev, out.terminated[b], out.truncated[b] = laws.step_event(
            ev, reached, steps[b], par.max_steps
        )
        out.event[b] = ev
        out.reward[b] = laws.reward(par.reward, ev, dqb, out.hit_joint[b])


@kernel(_nrt=False, nogil=True)
def control_step(q, dq, steps, action, active, arrays, ws, out):  # pragma: no cover
    """One control step of a batch, in place on ``q``, ``dq`` ``(B, n)`` and ``steps`` ``(B,)``.

    Exactly :meth:`armrl.sim.batch.BatchSim.step` (see the module docstring), of the lanes
    where ``active`` ``(B,)`` is true (every lane if it is None).  ``action``
    ``(B, n)`` is clipped to ``[-bound, bound]`` in place; if any active lane's action holds
    NaN or infinity, ``ValueError`` is raised before any lane moves.  ``arrays`` is a
    :class:`StepArrays`, ``ws`` a :class:`Workspace` and ``out`` (the results) a
    :class:`StepOutputs`, the three as plain tuples (:func:`plain`).

    Compiled without numba's reference counting (``_nrt=False``: nothing is allocated
    here), which would otherwise cost a third of the time in atomic increments.
    """
    check_actions(action, active)
    step_lanes(q, dq, steps, action, active, step_arrays(arrays), Workspace(*ws),
               StepOutputs(*out))  # fmt: skip
