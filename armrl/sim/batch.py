"""The batched simulator: ``B`` independent arms stepped together.

Each control step integrates ``substeps`` steps of the scene's time step ``dt``
with semi-implicit (symplectic) Euler, the scheme PyBullet uses::

    ddq = ABA(q, dq, tau)        # pin.abaInParallel over the batch
    dq  = dq + dt * ddq
    q   = q  + dt * dq

and checks, after every substep, joint limits and obstacle contact
(``pin.computeCollisionsInParallel``).  A lane that hits something stops
there: its state is frozen at the substep of contact for the rest of the
control step.  The destination and the speed rule are judged on the state at
the end of the control step.

Control modes
-------------
``torque``
    The action is the joint torque (Nm), held for the whole control period.
``position``
    The action is a position change ``dtheta`` (rad).  The set point
    ``theta_t + dtheta`` is held over the period and the PD law of Eq. 7 is
    evaluated at every substep against it::

        tau = k1 * (theta_t + dtheta - theta) - k2 * dtheta_dot

    At the period's first substep this is exactly Eq. 7,
    ``tau = k1 * dtheta - k2 * dtheta_dot``.  Holding the torque of Eq. 7
    constant over the period instead is unstable near the stretched arm.

Both torques are clipped to the URDF's effort limits (actuator saturation)
and position actions to ``sim.max_position_change``; non-finite actions
raise ``ValueError``.

Rewards follow section 3 of the paper (:func:`reward`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from armrl.errors import PlanarModelError, SceneError
from armrl.model.scene import Scene

NONE, GOAL, COLLISION, JOINT_LIMIT, TIMEOUT, BLOWUP = range(6)
EVENT_NAMES = (None, "goal", "collision", "joint_limit", "timeout", "blowup")
MODES = ("torque", "position")
BACKENDS = ("numba", "pinocchio")


@dataclass
class StepResult:
    """What one control step of the batch produced; every array is ``(B,)``.

    Attributes
    ----------
    reward
        The reinforcement of section 3.
    event
        One of the event codes ``NONE, GOAL, COLLISION, JOINT_LIMIT, TIMEOUT, BLOWUP``.
    terminated
        The trial ended at the destination, in a collision or in a blow-up.
    truncated
        The trial reached ``sim.max_steps`` without ending.
    hit_joint
        Index of the joint whose link hit an obstacle or whose limit was hit (-1 otherwise).
    hit_obstacle
        Index of the obstacle hit (-1 otherwise).
    """

    reward: np.ndarray
    event: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    hit_joint: np.ndarray
    hit_obstacle: np.ndarray


def reward(scene: Scene, event: np.ndarray, dq: np.ndarray, hit_joint: np.ndarray) -> np.ndarray:
    """The reinforcement schedule of the paper's section 3, for a batch.

    1. Destination reached: ``r = 0.5 + 0.5 * exp(-(|dtheta_1| + |dtheta_2| + ...))``.
    2. Collision with an obstacle or a joint limit: ``r = -0.025 * |dtheta_i|`` of the link
       ``i`` involved, but never below ``-0.30``.  A blow-up gets ``-0.30``.
    3. Otherwise, if any ``|dtheta_i| > 10`` rad/s: ``r = -0.05``; else ``r = 0``.

    Parameters
    ----------
    scene
        Supplies the constants (``[reward]`` table).
    event
        Event codes ``(B,)``.
    dq
        Joint velocities ``(B, n)`` at the moment of the event (end of step otherwise).
    hit_joint
        The joint involved in a collision, ``(B,)``.
    """
    rc = scene.config.reward
    speed = np.abs(dq)
    r = np.where(speed.max(axis=1) > rc.speed_limit, rc.speed_penalty, 0.0)
    r = np.where(event == GOAL, rc.goal + rc.goal_slow * np.exp(-speed.sum(axis=1)), r)
    involved = np.take_along_axis(speed, np.maximum(hit_joint, 0)[:, None], axis=1)[:, 0]
    crash = np.maximum(-rc.collision_gain * involved, rc.collision_floor)
    r = np.where((event == COLLISION) | (event == JOINT_LIMIT), crash, r)
    return np.where(event == BLOWUP, rc.collision_floor, r)


class BatchSim:
    """``B`` independent arms of one scene, stepped together.

    Parameters
    ----------
    scene
        The scene.
    batch
        Number of lanes ``B``.
    mode
        ``"torque"`` or ``"position"``.
    threads
        Threads for Pinocchio's parallel ABA and collision checks.
    backend
        ``"numba"``: :meth:`step` runs the compiled planar kernel of :mod:`armrl.sim.planar`
        (:class:`~armrl.errors.PlanarModelError` if the arm's collision geometry is not
        in-plane cylinders); ``"pinocchio"``: Pinocchio's ABA and coal's collision checks
        (the reference); ``"auto"``: numba where the arm allows it, else Pinocchio, with
        a warning.

    Attributes
    ----------
    q, dq
        Joint angles and velocities, C-contiguous ``(B, n)``.
    steps
        Control steps taken in each lane's current trial, ``(B,)``.
    backend
        The backend in use, ``"numba"`` or ``"pinocchio"``.
    end_q
        Joint angles in which each lane's last ended trial ended, ``(B, n)``: set by
        :meth:`step` (and the fused loop of :mod:`armrl.train.fused`) for the lanes whose
        trial ends, so that the final state stays known after a lane is restarted.
    """

    def __init__(
        self,
        scene: Scene,
        batch: int = 1,
        mode: str = "torque",
        threads: int = 1,
        backend: str = "auto",
    ) -> None:
        if backend not in ("auto", *BACKENDS):
            raise ValueError(f"backend must be 'auto' or one of {BACKENDS}, got {backend!r}")
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if batch < 1:
            raise ValueError(f"batch must be >= 1, got {batch}")
        self.scene, self.arm, self.mode, self.threads = scene, scene.arm, mode, threads
        self.checker = scene.checker(threads)
        self.batch, self.n = batch, scene.arm.n_joints
        self.q = np.zeros((batch, self.n))
        self.dq = np.zeros((batch, self.n))
        self.steps = np.zeros(batch, dtype=np.int64)
        self.end_q = np.zeros((batch, self.n))
        self._ddq = np.zeros((batch, self.n))
        self._tau = np.zeros((batch, self.n))
        cfg = scene.config
        self._limit = (
            scene.arm.effort if mode == "torque" else np.full(self.n, cfg.sim.max_position_change)
        )
        self._fast, self.backend = None, "pinocchio"
        if backend != "pinocchio":
            from armrl.sim.planar import (
                PlanarStepper,  # here: armrl.sim.planar imports armrl.sim.batch
            )

            try:
                self._fast, self.backend = PlanarStepper(scene, mode), "numba"
            except PlanarModelError as exc:
                if backend == "numba":
                    raise PlanarModelError(f"{exc}: use backend='pinocchio' or 'auto'") from None
                warnings.warn(
                    f"{exc}; this arm is simulated with Pinocchio and coal instead "
                    "(correct, but several times slower)",
                    RuntimeWarning,
                    stacklevel=2,
                )

    # -- state ----------------------------------------------------------------------------------
    def set_state(self, lanes: np.ndarray, q: np.ndarray, dq: np.ndarray | None = None) -> None:
        """Place lanes (an index or boolean array) at ``q`` (and ``dq``, default rest) and
        restart their trial step counters."""
        self.q[lanes] = q
        self.dq[lanes] = 0.0 if dq is None else dq
        self.steps[lanes] = 0

    def observation(self) -> np.ndarray:
        """The paper's state ``x = [theta_1, dtheta_1, theta_2, dtheta_2, ...]``, ``(B, 2n)``."""
        return np.stack([self.q, self.dq], axis=2).reshape(self.batch, 2 * self.n)

    def kernel_args(self) -> tuple[np.ndarray, ...]:
        """``(q, dq, steps, bound, par, body, limits, cyl, obs)``: the state and the
        numba backend's arrays, as :func:`armrl.sim.planar.step_lanes` takes them."""
        if self._fast is None:
            raise ValueError("kernel_args: only the numba backend has compiled kernels")
        return (self.q, self.dq, self.steps, *self._fast.kernel_args())

    def end_effector(self) -> np.ndarray:
        """End-effector positions ``(B, 2)``."""
        return self.arm.end_effector(self.q)

    def in_collision(self, q: np.ndarray) -> np.ndarray:
        """Which configurations ``(K, n)`` touch an obstacle or lie outside the limits."""
        q = np.ascontiguousarray(q, dtype=float)
        out = ((q < self.arm.lower) | (q > self.arm.upper)).any(axis=1)
        return out | self.checker.any_collision(q)

    # -- dynamics -------------------------------------------------------------------------------
    def check_action(self, action: np.ndarray) -> np.ndarray:
        """Validate a ``(B, n)`` action and clip it to the actuator bounds."""
        action = np.asarray(action, dtype=float)
        if action.shape != (self.batch, self.n):
            raise ValueError(f"action must have shape {(self.batch, self.n)}, got {action.shape}")
        if not np.isfinite(action).all():
            raise ValueError("action contains NaN or infinity")
        return np.clip(action, -self._limit, self._limit)

    def step(self, action: np.ndarray) -> StepResult:
        """Advance every lane by one control step.

        Parameters
        ----------
        action
            ``(B, n)`` torques (Nm) or position changes (rad), by :attr:`mode`.  It is
            validated and clipped as by :meth:`check_action` (the numba backend does both
            inside its kernel, on a copy).
        """
        if self._fast is not None:
            action = np.array(action, dtype=np.float64, order="C")  # a copy: clipped in place
            if action.shape != (self.batch, self.n):
                raise ValueError(
                    f"action must have shape {(self.batch, self.n)}, got {action.shape}"
                )
            result = StepResult(*self._fast.step(self.q, self.dq, self.steps, action))
        else:
            result = self._step_reference(action)
        ended = result.terminated | result.truncated
        self.end_q[ended] = self.q[ended]
        return result

    def _step_reference(self, action: np.ndarray) -> StepResult:
        """:meth:`step` with Pinocchio's ABA and coal's collision checks."""
        action = self.check_action(action)
        cfg = self.scene.config
        dt, arm = cfg.sim.dt, self.arm
        alive = np.ones(self.batch, dtype=bool)
        event = np.zeros(self.batch, dtype=np.int64)
        hit_joint = np.full(self.batch, -1, dtype=np.int64)
        hit_obstacle = np.full(self.batch, -1, dtype=np.int64)
        target = self.q + action if self.mode == "position" else None
        tau, ddq, effort = self._tau, self._ddq, arm.effort
        for _ in range(cfg.sim.substeps):
            if target is not None:
                np.clip(
                    cfg.pd.k1 * (target - self.q) - cfg.pd.k2 * self.dq, -effort, effort, out=tau
                )
            else:
                tau[:] = action
            arm.aba_batch(self.q, self.dq, tau, ddq, self.threads)
            ddq *= (dt * alive)[:, None]
            self.dq += ddq
            self.q += (dt * alive)[:, None] * self.dq
            bad = alive & ~(np.abs(self.dq) <= cfg.sim.max_speed).all(axis=1)
            if bad.any():  # keep NaN out of the state and of the collision checker
                self.q[bad] = np.clip(np.nan_to_num(self.q[bad]), arm.lower, arm.upper)
                self.dq[bad] = 0.0
            outside = alive & ~bad & ((self.q < arm.lower) | (self.q > arm.upper)).any(axis=1)
            touch = alive & ~bad & ~outside & self.checker.any_collision(self.q)
            if bad.any() or outside.any() or touch.any():
                self._record(bad, outside, touch, event, hit_joint, hit_obstacle)
                alive &= ~(bad | outside | touch)
                if not alive.any():
                    break
        self.steps += 1
        reached = alive & (
            np.linalg.norm(self.end_effector() - self.scene.goal, axis=1) <= cfg.goal.tolerance
        )
        event[reached] = GOAL
        terminated = event != NONE
        truncated = ~terminated & (self.steps >= cfg.sim.max_steps)
        event[truncated] = TIMEOUT
        r = reward(self.scene, event, self.dq, hit_joint)
        return StepResult(r, event, terminated, truncated, hit_joint, hit_obstacle)

    def _record(self, bad, outside, touch, event, hit_joint, hit_obstacle) -> None:
        """Fill event codes and what was hit for lanes that just ended (rare: event handling)."""
        event[bad] = BLOWUP
        event[outside] = JOINT_LIMIT
        past = (self.q < self.arm.lower) | (self.q > self.arm.upper)
        hit_joint[outside] = np.argmax(past[outside], axis=1)
        event[touch] = COLLISION
        for lane in np.flatnonzero(touch):
            hit_joint[lane], hit_obstacle[lane] = self.checker.first_contact(self.q[lane])


SCREEN_BAND = 1e-4  # m: start screening leaves cases this close to a boundary to the reference


def _start_ok(sim: BatchSim, q: np.ndarray) -> np.ndarray:
    """Which configurations ``q`` ``(K, n)`` are valid starts: clear of the obstacles (coal,
    :attr:`BatchSim.checker`) and with the end effector farther than twice the goal
    tolerance from the destination (:meth:`armrl.model.arm.Arm.end_effector`).

    With the numba backend the planar model answers first (:func:`armrl.sim.planar.screen_starts`)
    and the reference checks run only on configurations within ``SCREEN_BAND`` of contact
    or of the distance limit; the planar distances agree with coal's to 2.5e-6 m and its
    end effector with Pinocchio's to 1e-12 m (``tests/test_fastsim.py``), so the answers
    are the reference's, 15 times faster.
    """
    far = 2 * sim.scene.config.goal.tolerance
    q = np.ascontiguousarray(q, dtype=float)
    if sim._fast is not None:
        ok, unsure = sim._fast.screen_starts(q, sim.scene.goal, far, SCREEN_BAND)
        if unsure.any():
            ok[unsure] = _start_ok_reference(sim, q[unsure], far)
        return ok
    return _start_ok_reference(sim, q, far)


def _start_ok_reference(sim: BatchSim, q: np.ndarray, far: float) -> np.ndarray:
    near = np.linalg.norm(sim.arm.end_effector(q) - sim.scene.goal, axis=1)
    return ~sim.checker.any_collision(q) & (near > far)


def sample_starts(sim: BatchSim, rng: np.random.Generator, count: int) -> np.ndarray:
    """Draw ``count`` random collision-free configurations ``(count, n)`` from ``rng``.

    Angles are uniform within the joint limits less ``sim.start_margin``; a draw is
    rejected if the arm touches an obstacle or its end effector already lies within
    twice the goal tolerance of the destination.

    Raises
    ------
    armrl.SceneError
        If 1000 rounds of draws find too few such configurations.
    """
    arm, cfg = sim.arm, sim.scene.config
    lo, hi = arm.lower + cfg.sim.start_margin, arm.upper - cfg.sim.start_margin
    out = np.empty((0, sim.n))
    for _ in range(1000):
        q = rng.uniform(lo, hi, size=(max(2 * count, 16), sim.n))
        ok = _start_ok(sim, q)
        out = np.concatenate([out, q[ok]])
        if len(out) >= count:
            return out[:count]
    raise SceneError(
        f"{sim.scene.path or 'scene'}: could not find collision-free start configurations "
        "away from the destination: do the obstacles fill the workspace?"
    )


class StartSampler:
    """Random starts for every lane, each lane drawing from its own generator.

    Starts are drawn in blocks per lane, so a lane's sequence of starts depends
    only on its own generator, never on the other lanes.

    Parameters
    ----------
    sim
        The batch the starts are for.
    rngs
        One generator per lane.
    block
        Starts drawn at once for a lane whose buffer ran out.
    """

    def __init__(self, sim: BatchSim, rngs: list[np.random.Generator], block: int = 64) -> None:
        if len(rngs) != sim.batch:
            raise ValueError(f"need {sim.batch} generators, got {len(rngs)}")
        self.sim, self.rngs, self.block = sim, rngs, block
        self._buf = np.zeros((sim.batch, block, sim.n))
        self._pos = np.full(sim.batch, block)

    def reset(self, lanes: np.ndarray) -> None:
        """Put the lanes (indices) at new random starts, at rest."""
        lanes = np.asarray(lanes, dtype=np.int64)
        for lane in lanes[self._pos[lanes] >= self.block]:  # rare: one refill per block trials
            self._buf[lane] = sample_starts(self.sim, self.rngs[lane], self.block)
            self._pos[lane] = 0
        self.sim.set_state(lanes, self._buf[lanes, self._pos[lanes]])
        self._pos[lanes] += 1

    def buffers(self) -> tuple[np.ndarray, np.ndarray]:
        """``(starts, position)``: the drawn starts ``(B, block, n)`` and each lane's next
        unused one ``(B,)``, shared, not copied.  The kernels of :mod:`armrl.train.fused` take
        starts from them exactly as :meth:`reset` does and leave the refills to it."""
        return self._buf, self._pos

    def state(self) -> dict[str, np.ndarray]:
        """The buffers, for checkpoints."""
        return {"buf": self._buf.copy(), "pos": self._pos.copy()}

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore :meth:`state`."""
        self._buf[...] = state["buf"]
        self._pos[...] = state["pos"]
