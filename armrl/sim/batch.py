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

The laws (Eq. 7, the events and the reward of section 3) are those of
:mod:`armrl.sim.laws`, which both backends call.
"""

from __future__ import annotations

import warnings

import numpy as np

from armrl.errors import PlanarModelError
from armrl.model.scene import Scene
from armrl.sim import laws
from armrl.sim.events import (
    BLOWUP,
    COLLISION,
    MODES,
    NONE,
    StepResult,
)
from armrl.sim.planar import PlanarStepper
from armrl.sim.step import SimArrays, tip_positions
from armrl.sim.threads import lane_ranges, resolve

BACKENDS = ("numba", "pinocchio")
# lanes per thread of Pinocchio's parallel calls: a lane costs it some 30x a compiled step
PINOCCHIO_LANES_PER_THREAD = 32


def reward(scene: Scene, event: np.ndarray, dq: np.ndarray, hit_joint: np.ndarray) -> np.ndarray:
    """The reinforcement schedule of the paper's section 3 (:func:`armrl.sim.laws.reward`)
    for a batch.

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
    out = np.empty(len(event))
    law = laws.reward_law(scene.config.reward)
    laws.rewards(law, np.asarray(event, np.int64), np.ascontiguousarray(dq, float),
                 np.asarray(hit_joint, np.int64), out)  # fmt: skip
    return out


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
        Threads the lanes are split over (0, the default: every core; 1: one): the
        compiled backend's control steps (:mod:`armrl.sim.threads`; a batch gets one thread
        per 1024 lanes at most, :data:`armrl.sim.planar.MIN_LANES_PER_THREAD`) and the
        fused training loop of :mod:`armrl.train.fused` (one
        per 4), or Pinocchio's parallel ABA and collision checks (one per 32).  Results
        are the same for any number.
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
    stepper
        The compiled planar backend (:class:`~armrl.sim.planar.PlanarStepper`), or None
        with the Pinocchio backend.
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
        threads: int = 0,
        backend: str = "auto",
    ) -> None:
        if backend not in ("auto", *BACKENDS):
            raise ValueError(f"backend must be 'auto' or one of {BACKENDS}, got {backend!r}")
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if batch < 1:
            raise ValueError(f"batch must be >= 1, got {batch}")
        self.scene, self.arm, self.mode = scene, scene.arm, mode
        self.threads = resolve(threads)
        # Pinocchio's parallel ABA and checks hand over per substep: one thread per 32 lanes
        self._pin_threads = len(lane_ranges(batch, self.threads, PINOCCHIO_LANES_PER_THREAD))
        self.checker = scene.checker(self._pin_threads)
        self.batch, self.n = batch, scene.arm.n_joints
        self.q = np.zeros((batch, self.n))
        self.dq = np.zeros((batch, self.n))
        self.steps = np.zeros(batch, dtype=np.int64)
        self.end_q = np.zeros((batch, self.n))
        self._ddq = np.zeros((batch, self.n))
        self._tau = np.zeros((batch, self.n))
        self._fr = np.empty((self.n, 5))  # the planar frames of one lane, scratch of tip()
        cfg = scene.config
        self._limit = (
            scene.arm.effort if mode == "torque" else np.full(self.n, cfg.sim.max_position_change)
        )
        self.stepper: PlanarStepper | None = None
        self.backend = "pinocchio"
        if backend != "pinocchio":
            try:
                self.stepper, self.backend = PlanarStepper(scene, mode), "numba"
                par = self.stepper.arrays.params
                self._tip = (self.stepper.arrays.body, par.tip_joint, par.tip_x, par.tip_y)
            except PlanarModelError as exc:
                if backend == "numba":
                    raise PlanarModelError(f"{exc}: use backend='pinocchio' or 'auto'") from None
                warnings.warn(
                    f"{exc}; this arm is simulated with Pinocchio and coal instead (exact: "
                    "every substep runs Pinocchio's ABA and coal's checks of each link "
                    "shape, a mesh's triangles, against each obstacle), about 13x slower "
                    "per arm step than the compiled backend on one lane and 30-40x on 32 "
                    "or more (docs/performance.md; `armrl bench` measures it here)",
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

    def observation(self, tip: bool = False) -> np.ndarray:
        """The paper's state ``x = [theta_1, dtheta_1, theta_2, dtheta_2, ...]``, ``(B, 2n)``;
        with ``tip``, followed by the tip's offset from the destination, ``(B, 2n + 2)``."""
        x = np.stack([self.q, self.dq], axis=2).reshape(self.batch, 2 * self.n)
        if not tip:
            return x
        return np.concatenate([x, self.tip() - self.scene.goal], axis=1)

    def arrays(self) -> SimArrays:
        """The state and the compiled backend's arrays as the kernels take them
        (:func:`armrl.sim.step.step_lanes`), shared, not copied."""
        if self.stepper is None:
            raise ValueError("arrays: only the numba backend has compiled kernels")
        return SimArrays(self.q, self.dq, self.steps, self.stepper.arrays)

    def end_effector(self) -> np.ndarray:
        """End-effector positions ``(B, 2)``."""
        return self.arm.end_effector(self.q)

    def tip(self) -> np.ndarray:
        """End-effector positions ``(B, 2)`` by the compiled planar model, which agrees with
        Pinocchio's (:meth:`end_effector`, used without it) to 1e-12 m
        (``tests/test_planar.py``), at a tenth of the cost on a batch."""
        if self.stepper is None:
            return self.end_effector()
        out = np.empty((self.batch, 2))
        tip_positions(self.q, *self._tip, self._fr, out)
        return out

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

    def step(self, action: np.ndarray, active: np.ndarray | None = None) -> StepResult:
        """Advance every lane by one control step.

        Parameters
        ----------
        action
            ``(B, n)`` torques (Nm) or position changes (rad), by :attr:`mode`.  It is
            validated and clipped as by :meth:`check_action` (the numba backend does both
            inside its kernel, on a copy).
        active
            ``(B,)`` bool: step only these lanes (default all).  The others keep their
            state and step count, whatever their action, and report no event and a zero
            reward.
        """
        if active is not None:
            active = np.ascontiguousarray(active, dtype=np.bool_)
            if active.shape != (self.batch,):
                raise ValueError(f"active must have shape {(self.batch,)}, got {active.shape}")
        if self.stepper is not None:
            action = np.array(action, dtype=np.float64, order="C")  # a copy: clipped in place
            if action.shape != (self.batch, self.n):
                raise ValueError(
                    f"action must have shape {(self.batch, self.n)}, got {action.shape}"
                )
            out = self.stepper.step(self.q, self.dq, self.steps, action, active, self.threads)
            result = StepResult(*out)
        else:
            result = self._step_reference(action, active)
        ended = result.terminated | result.truncated
        if ended.any():
            self.end_q[ended] = self.q[ended]
        return result

    def _step_reference(self, action: np.ndarray, active: np.ndarray | None) -> StepResult:
        """:meth:`step` with Pinocchio's ABA and coal's collision checks."""
        alive = np.ones(self.batch, dtype=bool)
        if active is not None:
            alive[:] = active
            action = np.asarray(action, dtype=float)
            if action.shape == (self.batch, self.n):  # an inactive lane's may be anything
                action = np.where(alive[:, None], action, 0.0)
        action = self.check_action(action)
        cfg = self.scene.config
        dt, arm = cfg.sim.dt, self.arm
        stepped = alive.copy()
        event = np.zeros(self.batch, dtype=np.int64)
        now = np.zeros(self.batch, dtype=np.int64)  # the events of one substep
        hit_joint = np.full(self.batch, -1, dtype=np.int64)
        hit_obstacle = np.full(self.batch, -1, dtype=np.int64)
        target = self.q + action if self.mode == "position" else None
        tau, ddq, effort = self._tau, self._ddq, arm.effort
        for _ in range(cfg.sim.substeps):
            if target is not None:
                laws.pd_torques(
                    cfg.pd.k1, cfg.pd.k2, target, self.q, self.dq, effort, arm.continuous, tau
                )
            else:
                tau[:] = action
            arm.aba_batch(self.q, self.dq, tau, ddq, self._pin_threads)
            ddq *= (dt * alive)[:, None]
            self.dq += ddq
            self.q += (dt * alive)[:, None] * self.dq
            laws.wrap_angles(self.q, arm.continuous)
            laws.substep_events(
                self.q, self.dq, alive, arm.lower, arm.upper, cfg.sim.max_speed, now, hit_joint
            )
            bad = now == BLOWUP
            if bad.any():  # keep NaN out of the state and of the collision checker
                self.q[bad] = np.clip(np.nan_to_num(self.q[bad]), arm.lower, arm.upper)
                self.dq[bad] = 0.0
            touch = alive & (now == NONE) & self.checker.any_collision(self.q)
            for lane in np.flatnonzero(touch):  # rare: event handling
                now[lane] = COLLISION
                hit_joint[lane], hit_obstacle[lane] = self.checker.first_contact(self.q[lane])
            ended = now != NONE
            if ended.any():
                event[ended] = now[ended]
                alive &= ~ended
                if not alive.any():
                    break
        self.steps += stepped
        reached = alive & (
            np.linalg.norm(self.end_effector() - self.scene.goal, axis=1) <= cfg.goal.tolerance
        )
        terminated = np.empty(self.batch, dtype=bool)
        truncated = np.empty(self.batch, dtype=bool)
        laws.step_events(event, reached, self.steps, cfg.sim.max_steps, terminated, truncated)
        r = np.where(stepped, reward(self.scene, event, self.dq, hit_joint), 0.0)
        event[~stepped], terminated[~stepped], truncated[~stepped] = NONE, False, False
        return StepResult(r, event, terminated, truncated, hit_joint, hit_obstacle)
