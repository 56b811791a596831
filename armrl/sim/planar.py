"""The planar model of an arm and the ``numba`` backend of :class:`armrl.sim.batch.BatchSim`.

:class:`PlanarModel` is an arm's in-plane parameters, taken from its Pinocchio model;
:class:`PlanarChecker` its contact checks and :class:`PlanarStepper` the compiled
control step of a batch, both running the kernels of :mod:`armrl.sim.kernels` and
:mod:`armrl.sim.step`.

Why a planar model is exact
---------------------------
Every joint axis of an armrl arm is parallel to the world z axis (checked by
:class:`armrl.model.arm.Arm`).  Write ``R_k(q)`` for the world rotation of joint
``k``'s frame and ``s_k = +-1`` for the sign of its world axis along z (``-1``
for an axis ``0 0 -1``, or for ``0 0 1`` in an arm flipped by pi about x).  A
rotation about a world-z axis leaves world z fixed, so by induction along the
chain::

    R_k(q) = Rz(phi_k) R_k(0),    phi_k = s_1 q_1 + ... + s_k q_k,
    p_k(q) = p_{k-1}(q) + Rz(phi_{k-1}) (p_k(0) - p_{k-1}(0)).

Each body therefore gets a *planar frame*: its origin is the joint's world
``(x, y)`` and its axes are the world x and y axes turned by ``phi_k``.  At
``q = 0`` every planar frame is parallel to the world, so a joint's placement
in its parent's planar frame is the in-plane offset ``d_k = p_k(0) - p_{k-1}(0)``
with angle 0 (an angle is kept in :class:`PlanarModel` for generality), and
every point of a body (centre of mass, collision cylinder, tip) is the constant
``(R_k(0) x)_xy``.  Joint origins rotated about z, axes ``0 0 -1``, y-up files,
arms flipped by pi about x and fixed links (which Pinocchio merges into
``model.inertias`` and ``model.jointPlacements``) all end up in ``R_k(0)`` and
``s_k``.  Only the in-plane part of the dynamics is needed: the kinetic energy
of a body is ``m |v_com|^2 / 2 + I_zz phi_dot^2 / 2``, with ``I_zz`` the
rotational inertia about the world-z axis through the centre of mass, and
gravity along z does no work.  Products of inertia, inertial frames tilted
about x or y and centres of mass off the plane only load the joints' bearings.

The kernels that run the model are in :mod:`armrl.sim.kernels` (dynamics, frames and
contacts) and :mod:`armrl.sim.step` (the control step).
"""

from __future__ import annotations

import functools
import weakref
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from armrl.errors import PlanarModelError
from armrl.model.arm import Arm
from armrl.model.collision import OBSTACLE_HEIGHT, Obstacle
from armrl.sim import kernels
from armrl.sim.kernels import (
    B_ANGLE,
    B_DX,
    B_DY,
    B_I0,
    B_MASS,
    B_MCX,
    B_MCY,
    B_SIGN,
    BOX,
    C_AX,
    C_AY,
    C_BOUND,
    C_BX,
    C_BY,
    C_JOINT,
    C_RADIUS,
    CIRCLE,
    O_BOUND,
    O_COS,
    O_CX,
    O_CY,
    O_HX,
    O_HY,
    O_KIND,
    O_RADIUS,
    O_SIN,
)
from armrl.sim.laws import reward_law
from armrl.sim.step import (
    StepArrays,
    StepParams,
    check_actions,
    control_step,
    plain,
    step_outputs,
    workspace,
)
from armrl.sim.threads import lane_ranges, run_all

# lanes per thread below which a control step keeps them on fewer threads.  A step is too
# short to share: on the 2-core VM of docs/performance.md a step of 256 lanes split over
# 2 threads ran at 0.57x one thread's rate, of 1024 at 0.96x and of 2048 at 1.12x, the
# hand-over to the pool and back costing some hundred microseconds.  Training splits its
# lanes over threads for whole chunks of steps instead (armrl.train.fused).
MIN_LANES_PER_THREAD = 1024

_PLANE_TOL = 1e-9


def _shape_name(shape: coal.CollisionGeometry) -> str:
    """What a link's collision shape is, for messages: ``"mesh"``, ``"box"``, ``"sphere"``."""
    if isinstance(shape, coal.BVHModelBase):
        return "mesh"
    return {coal.Box: "box", coal.Sphere: "sphere"}.get(type(shape), type(shape).__name__)


@dataclass
class PlanarModel:
    """The in-plane parameters of a planar serial arm (see the module docstring).

    Every body ``k`` has a planar frame at its joint's world ``(x, y)`` turned by
    ``phi_k = sum_{j <= k} (angle_j + sign_j q_j)``; all positions below are in it.

    Attributes
    ----------
    offset
        Joint origins in the parent's planar frame (the world for joint 0), ``(n, 2)``.
    angle
        Placement angles about z in the parent's planar frame, ``(n,)`` (0 from :meth:`from_arm`).
    sign
        ``+1`` or ``-1``: whether the joint turns its body about world +z or -z, ``(n,)``.
    mass, com, inertia
        Body masses ``(n,)`` (fixed links merged), centres of mass ``(n, 2)`` and
        rotational inertias about the world-z axis through the centre of mass ``(n,)``.
    gravity
        In-plane world gravity ``(2,)``.
    cyl_joint, cyl_start, cyl_end, cyl_radius
        Collision cylinders: joint index ``(m,)``, axis ends ``(m, 2)`` and radius ``(m,)``.
    tip_joint, tip
        The end effector: a point ``(2,)`` of body ``tip_joint``.
    lower, upper, effort
        Joint limits (rad) and effort limits (Nm), ``(n,)``.
    wrap
        Joints without limits (``continuous``), ``(n,)`` bool: their angles are kept in
        ``[-pi, pi)``, the range ``lower``, ``upper`` gives them.
    """

    offset: np.ndarray
    angle: np.ndarray
    sign: np.ndarray
    mass: np.ndarray
    com: np.ndarray
    inertia: np.ndarray
    gravity: np.ndarray
    cyl_joint: np.ndarray
    cyl_start: np.ndarray
    cyl_end: np.ndarray
    cyl_radius: np.ndarray
    tip_joint: int
    tip: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    effort: np.ndarray
    wrap: np.ndarray

    @classmethod
    def from_arm(cls, arm: Arm) -> PlanarModel:
        """Extract the planar model of an :class:`~armrl.model.arm.Arm` from its Pinocchio model.

        Raises
        ------
        PlanarModelError
            If the collision geometry of a moving link is not a cylinder lying in the
            plane within the obstacles' height (a mesh, a box or a sphere, or a tilted
            cylinder: the planar collision model would differ from coal's);
            ``backend="pinocchio"`` simulates such arms, and ``BatchSim(backend="auto")``
            falls back to it.  No capsules are fitted around meshes: the fallback is exact.
        """
        model = arm.model
        data = model.createData()
        q0 = pin.neutral(model)
        pin.forwardKinematics(model, data, q0)
        jac = np.asarray(pin.computeJointJacobians(model, data, q0)).reshape(6, model.nv)
        n = arm.n_joints
        rot = np.array([data.oMi[k + 1].rotation for k in range(n)])
        pos = np.array([data.oMi[k + 1].translation for k in range(n)])
        sign = np.sign(jac[5])
        prev = np.vstack([np.zeros((1, 3)), pos[:-1]])
        offset = (pos - prev)[:, :2]
        mass, com, inertia = np.empty(n), np.empty((n, 2)), np.empty(n)
        for k in range(n):
            body = model.inertias[k + 1]
            axis = rot[k].T @ np.array([0.0, 0.0, 1.0])  # world z in the joint frame
            mass[k] = body.mass
            com[k] = (rot[k] @ body.lever)[:2]
            inertia[k] = axis @ body.inertia @ axis
        for g in arm.collision_model.geometryObjects:
            if g.parentJoint != 0 and not isinstance(g.geometry, coal.Cylinder):
                raise PlanarModelError(
                    f"{arm.path}: collision geometry '{g.name}' is a {_shape_name(g.geometry)}, "
                    "not a cylinder (the compiled planar model has link cylinders only)"
                )
        starts, ends = [], []
        for cyl in arm.cylinders:
            r0, p0 = rot[cyl.joint], pos[cyl.joint]
            a, b = r0 @ cyl.start, r0 @ cyl.end
            length = np.linalg.norm(b - a)
            height = max(abs(p0[2] + a[2] - arm.plane_z), abs(p0[2] + b[2] - arm.plane_z))
            if abs(b[2] - a[2]) > _PLANE_TOL * max(length, 1.0):
                raise PlanarModelError(
                    f"{arm.path}: collision cylinder '{cyl.name}' does not lie in "
                    "the plane of motion"
                )
            if height + cyl.radius > OBSTACLE_HEIGHT / 2:
                raise PlanarModelError(
                    f"{arm.path}: collision cylinder '{cyl.name}' reaches beyond the "
                    "obstacles' height"
                )
            starts.append(a[:2])
            ends.append(b[:2])
        return cls(
            offset=offset,
            angle=np.zeros(n),
            sign=sign,
            mass=mass,
            com=com,
            inertia=inertia,
            gravity=np.array(model.gravity.linear[:2], dtype=float),
            cyl_joint=np.array([c.joint for c in arm.cylinders], dtype=np.int64),
            cyl_start=np.array(starts).reshape(-1, 2),
            cyl_end=np.array(ends).reshape(-1, 2),
            cyl_radius=np.array([c.radius for c in arm.cylinders], dtype=float),
            tip_joint=int(arm.tip_joint),
            tip=(rot[arm.tip_joint] @ arm.tip_local)[:2].copy(),
            lower=arm.lower.copy(),
            upper=arm.upper.copy(),
            effort=arm.effort.copy(),
            wrap=arm.continuous.copy(),
        )

    @property
    def n_joints(self) -> int:
        """Number of joints ``n``."""
        return len(self.mass)

    def pack_bodies(self) -> np.ndarray:
        """The bodies as the C-contiguous ``(n, 8)`` array the kernels take."""
        out = np.empty((self.n_joints, 8))
        out[:, B_DX], out[:, B_DY] = self.offset[:, 0], self.offset[:, 1]
        out[:, B_ANGLE], out[:, B_SIGN], out[:, B_MASS] = self.angle, self.sign, self.mass
        out[:, B_MCX], out[:, B_MCY] = self.mass * self.com[:, 0], self.mass * self.com[:, 1]
        out[:, B_I0] = self.inertia + self.mass * (self.com**2).sum(axis=1)
        return out

    def pack_cylinders(self) -> np.ndarray:
        """The collision cylinders as the C-contiguous ``(m, 7)`` array the kernels take."""
        out = np.empty((len(self.cyl_joint), 7))
        out[:, C_JOINT] = self.cyl_joint
        out[:, C_AX : C_AY + 1], out[:, C_BX : C_BY + 1] = self.cyl_start, self.cyl_end
        out[:, C_RADIUS] = self.cyl_radius
        half = np.linalg.norm(self.cyl_end - self.cyl_start, axis=1) / 2
        out[:, C_BOUND] = np.hypot(half, self.cyl_radius)
        return out

    # -- numpy-facing wrappers of the kernels ---------------------------------------------------
    def aba(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Joint accelerations ``ddq`` by the planar ABA, for ``(n,)`` or ``(B, n)`` inputs."""
        q, dq, tau = (np.asarray(x, dtype=float) for x in (q, dq, tau))
        shape = q.shape
        q2, dq2, tau2 = (np.ascontiguousarray(x.reshape(-1, self.n_joints)) for x in (q, dq, tau))
        out = np.empty_like(q2)
        kernels.aba_batch(self.pack_bodies(), self.gravity, q2, dq2, tau2, out)
        return out.reshape(shape)

    def frames(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World angle ``phi`` ``(..., n)`` and origin ``(..., n, 2)`` of every planar frame."""
        q = np.asarray(q, dtype=float)
        flat = np.ascontiguousarray(q.reshape(-1, self.n_joints))
        out = np.empty((flat.shape[0], self.n_joints, 5))
        kernels.frames_batch(self.pack_bodies(), flat, out)
        out = out.reshape(q.shape + (5,))
        return out[..., 4], out[..., 2:4]

    def points(self, q: np.ndarray, joint: int, local: np.ndarray) -> np.ndarray:
        """World positions ``(..., 2)`` of a point ``local`` ``(2,)`` of body ``joint``
        (:func:`armrl.sim.laws.tip_position`, through :func:`armrl.sim.kernels.points_batch`)."""
        q = np.asarray(q, dtype=float)
        flat = np.ascontiguousarray(q.reshape(-1, self.n_joints))
        out = np.empty((flat.shape[0], 2))
        x, y = (float(v) for v in local)
        kernels.points_batch(self.pack_bodies(), flat, int(joint), x, y, out)
        return out.reshape(q.shape[:-1] + (2,))

    def end_effector(self, q: np.ndarray) -> np.ndarray:
        """End-effector positions ``(..., 2)``."""
        return self.points(q, self.tip_joint, self.tip)

    def segments(self, q: np.ndarray) -> np.ndarray:
        """Ends of every collision cylinder's axis in the world plane, ``(..., m, 2, 2)``."""
        out = [
            np.stack([self.points(q, j, a), self.points(q, j, b)], axis=-2)
            for j, a, b in zip(self.cyl_joint, self.cyl_start, self.cyl_end, strict=True)
        ]
        return np.stack(out, axis=-3)


_MODELS: weakref.WeakKeyDictionary[Arm, PlanarModel] = weakref.WeakKeyDictionary()


def planar_model(arm: Arm) -> PlanarModel:
    """The planar model of ``arm`` (:meth:`PlanarModel.from_arm`), made once per arm and
    shared by every simulator and view of it.

    Raises
    ------
    PlanarModelError
        As :meth:`PlanarModel.from_arm`.
    """
    model = _MODELS.get(arm)
    if model is None:
        model = _MODELS[arm] = PlanarModel.from_arm(arm)
    return model


def pack_obstacles(obstacles: tuple[Obstacle, ...]) -> np.ndarray:
    """Obstacles as the C-contiguous ``(k, 9)`` array the kernels take."""
    out = np.zeros((len(obstacles), 9))
    for k, o in enumerate(obstacles):
        out[k, O_CX : O_CY + 1] = o.center
        if o.kind == "circle":
            out[k, O_KIND], out[k, O_RADIUS], out[k, O_BOUND] = CIRCLE, o.radius, o.radius
        elif o.kind == "box":
            hx, hy = o.size[0] / 2, o.size[1] / 2
            out[k, O_KIND], out[k, O_HX], out[k, O_HY] = BOX, hx, hy
            out[k, O_COS], out[k, O_SIN] = np.cos(o.angle), np.sin(o.angle)
            out[k, O_BOUND] = np.hypot(hx, hy)
        else:
            raise ValueError(f"obstacle '{o.name}': unknown kind {o.kind!r}")
    return out


class PlanarChecker:
    """The planar counterpart of :class:`armrl.model.collision.CollisionChecker`.

    Parameters
    ----------
    model
        The arm's planar model.
    obstacles
        The scene's obstacles.

    Attributes
    ----------
    pairs
        ``(joint index, obstacle index)`` of every (cylinder, obstacle) pair, cylinder-major:
        the order of ``CollisionChecker.pairs``.
    """

    def __init__(self, model: PlanarModel, obstacles: tuple[Obstacle, ...]) -> None:
        self.model, self.obstacles = model, obstacles
        self.bodies, self.cyl = model.pack_bodies(), model.pack_cylinders()
        self.obs = pack_obstacles(obstacles)
        self.pairs = [(int(j), oi) for j in model.cyl_joint for oi in range(len(obstacles))]

    def distances(self, q: np.ndarray) -> np.ndarray:
        """Signed distances (m) of every pair, ``(P,)`` for ``(n,)`` or ``(B, P)`` for
        ``(B, n)``; negative values are penetration depths."""
        q = np.asarray(q, dtype=float)
        flat = np.ascontiguousarray(q.reshape(-1, self.model.n_joints))
        out = np.empty((flat.shape[0], len(self.pairs)))
        kernels.distances_batch(self.bodies, self.cyl, self.obs, flat, out)
        return out.reshape(q.shape[:-1] + (len(self.pairs),))

    def first_pairs(self, q: np.ndarray) -> np.ndarray:
        """Index into :attr:`pairs` of the first touching pair of every configuration of a
        ``(B, n)`` batch, ``-1`` where nothing touches, ``(B,)``."""
        flat = np.ascontiguousarray(np.asarray(q, dtype=float).reshape(-1, self.model.n_joints))
        out = np.empty(flat.shape[0], dtype=np.int64)
        kernels.first_contact_batch(self.bodies, self.cyl, self.obs, flat, out)
        return out

    def any_collision(self, q: np.ndarray) -> np.ndarray:
        """Which configurations of a ``(B, n)`` batch touch an obstacle, ``(B,)``."""
        return self.first_pairs(q) >= 0

    def first_contact(self, q: np.ndarray) -> tuple[int, int]:
        """``(joint index, obstacle index)`` of the first touching pair of one configuration
        ``(n,)``, or ``(-1, -1)``."""
        k = int(self.first_pairs(np.asarray(q, dtype=float)[None])[0])
        return self.pairs[k] if k >= 0 else (-1, -1)


class PlanarStepper:
    """The ``numba`` backend of :class:`armrl.sim.batch.BatchSim`: one kernel call per control step.

    Parameters
    ----------
    scene
        The scene.
    mode
        ``"torque"`` or ``"position"``.
    """

    def __init__(self, scene, mode: str) -> None:
        self.model = model = planar_model(scene.arm)
        self.checker = PlanarChecker(model, scene.obstacles)
        cfg = scene.config
        params = StepParams(
            dt=float(cfg.sim.dt),
            substeps=int(cfg.sim.substeps),
            max_speed=float(cfg.sim.max_speed),
            position=mode == "position",
            k1=float(cfg.pd.k1),
            k2=float(cfg.pd.k2),
            gx=float(model.gravity[0]),
            gy=float(model.gravity[1]),
            goal_x=float(scene.goal[0]),
            goal_y=float(scene.goal[1]),
            tolerance=float(cfg.goal.tolerance),
            max_steps=int(cfg.sim.max_steps),
            tip_joint=int(model.tip_joint),
            tip_x=float(model.tip[0]),
            tip_y=float(model.tip[1]),
            wraps=bool(model.wrap.any()),
            reward=reward_law(cfg.reward),
        )
        n = model.n_joints
        bound = model.effort if mode == "torque" else np.full(n, cfg.sim.max_position_change)
        self.arrays = StepArrays(
            bound=np.ascontiguousarray(bound, dtype=np.float64),
            params=params,
            body=self.checker.bodies,
            lower=np.ascontiguousarray(model.lower, dtype=np.float64),
            upper=np.ascontiguousarray(model.upper, dtype=np.float64),
            effort=np.ascontiguousarray(model.effort, dtype=np.float64),
            wrap=np.ascontiguousarray(model.wrap, dtype=np.bool_),
            cyl=self.checker.cyl,
            obs=self.checker.obs,
        )
        self._plain = plain(self.arrays)  # as control_step takes them (plain tuples)
        self._thread_ws = [plain(workspace(n))]  # one per thread, the others made as needed

    def screen_starts(self, q: np.ndarray, goal: np.ndarray, far: float, band: float):
        """:func:`armrl.sim.kernels.screen_starts` of a C-contiguous ``(B, n)`` batch:
        ``(ok, unsure)``."""
        c, m = self.checker, self.model
        ok, unsure = np.empty(len(q), dtype=bool), np.empty(len(q), dtype=bool)
        args = (c.bodies, c.cyl, c.obs, m.tip_joint, m.tip, np.asarray(goal, float), far, band)
        kernels.screen_starts(*args, q, ok, unsure)
        return ok, unsure

    def step(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        steps: np.ndarray,
        action: np.ndarray,
        active: np.ndarray | None = None,
        threads: int = 1,
    ):
        """One control step of every lane (of those where ``active`` ``(B,)`` is true), in
        place on ``q``, ``dq`` ``(B, n)`` and ``steps`` ``(B,)``, the lanes split over up to
        ``threads`` threads (0: every core; :data:`MIN_LANES_PER_THREAD` lanes at least
        per thread), with the same results as on one.

        ``action`` ``(B, n)``, C-contiguous float64, is clipped to the actuator bounds in
        place; ``ValueError`` if an active lane's holds NaN or infinity (then nothing
        moves).  The outputs of inactive lanes are ``NONE`` events and zero rewards.

        Returns
        -------
        StepOutputs
            ``reward, event, terminated, truncated, hit_joint, hit_obstacle``, each ``(B,)``.
        """
        out = step_outputs(q.shape[0])
        few = threads == 1 or q.shape[0] < 2 * MIN_LANES_PER_THREAD  # one range: no split
        ranges = (
            [(0, q.shape[0])] if few else lane_ranges(q.shape[0], threads, MIN_LANES_PER_THREAD)
        )
        if len(ranges) == 1:
            control_step(q, dq, steps, action, active, self._plain, self._thread_ws[0], tuple(out))
            return out
        check_actions(action, active)  # before any lane moves, as on one thread
        while len(self._thread_ws) < len(ranges):
            self._thread_ws.append(plain(workspace(self.model.n_joints)))
        calls = []
        for (lo, hi), ws in zip(ranges, self._thread_ws, strict=False):
            part = tuple(x[lo:hi] for x in out)
            mask = None if active is None else active[lo:hi]
            calls.append(functools.partial(control_step, q[lo:hi], dq[lo:hi], steps[lo:hi],
                                           action[lo:hi], mask, self._plain, ws, part))  # fmt: skip
        run_all(calls)
        return out
