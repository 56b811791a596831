"""Compiled planar-chain kernels: the ``numba`` backend of :class:`armrl.sim.batch.BatchSim`.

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

The planar articulated-body algorithm
-------------------------------------
Featherstone's ABA (*Rigid Body Dynamics Algorithms*, 2008, Table 7.1) in the
3-D planar spatial algebra of his section 2.16: motion vectors
``(omega, vx, vy)`` (``v`` the velocity of the frame's origin), force vectors
``(n, fx, fy)`` (``n`` the moment about the origin).  The transform from a
parent frame to a child at offset ``r`` turned by ``theta = angle + s q`` is::

    X = [[1,                   0,  0],
         [s_t rx - c_t ry,   c_t, s_t],      c_t = cos(theta), s_t = sin(theta)
         [c_t rx + s_t ry,  -s_t, c_t]]

forces go back to the parent by ``X^T``, a body of mass ``m`` with centre of
mass ``c`` and inertia ``I_c`` about it has the spatial inertia
``[[I_c + m |c|^2, -m c_y, m c_x], [-m c_y, m, 0], [m c_x, 0, m]]``, the motion
subspace of a joint is ``S = (s, 0, 0)``, the cross products are
``v x u = (0, v_y u_w - w u_y, w u_x - v_x u_w)`` and
``v x* f = (v_x f_y - v_y f_x, -w f_y, w f_x)``, and gravity ``g`` enters as the
base acceleration ``(0, -g_x, -g_y)``.  Three passes over the chain (velocities
out, articulated inertias in, accelerations out) cost ``O(n)`` with 3 x 3
matrices.

Pinocchio is the reference: ``tests/test_fastsim.py`` holds :func:`aba_batch`
against ``pin.aba`` to 1e-10 relative on the packaged arm and on generated
1..5-link arms with every oddity above (measured: at most 4e-14).

Collisions
----------
A link cylinder lies in the plane and obstacles are z-extruded prisms (see
:mod:`armrl.model.collision`), so a pair's signed distance is the planar one between
the cylinder's rectangular footprint (axis segment widened by the radius) and
the obstacle's outline: for a circle, the signed distance of its centre to the
rectangle less its radius; for a box, minus the smallest overlap of the
projections on the four edge normals when they overlap (separating-axis
theorem), else the smallest distance of a corner of either rectangle to the
other.  Contact is ``distance <= 0``.  ``tests/test_fastsim.py`` holds these
against coal's ``distances`` and ``any_collision``.

The control step
----------------
:func:`control_step` runs a whole control step of a batch, lane by lane, with
exactly the semantics of :meth:`armrl.sim.batch.BatchSim.step` on the Pinocchio path
(actions checked for NaN and clipped to the actuator bounds, substeps of
semi-implicit Euler, the PD law evaluated every substep in position mode, torques
clipped to the effort limits, then at every substep the blow-up, joint-limit and
obstacle checks in that order, lanes frozen at the event, the goal checked at the
end, timeout, and the reward of :func:`armrl.sim.batch.reward`).  The first touching
pair is the first in the order of :attr:`armrl.model.collision.CollisionChecker.pairs`
(cylinders x obstacles).  Its body is :func:`step_lanes`, which the compiled
training loop of :mod:`armrl.train.fused` inlines as well; both are compiled
without numba's reference counting (``_nrt=False``), whose atomic operations on
the arrays passed between the inlined helpers otherwise took about a third of
the time, and take their scratch arrays (:func:`workspace`) from the caller.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
import pinocchio as pin

from armrl.errors import PlanarModelError
from armrl.model.arm import Arm
from armrl.model.collision import OBSTACLE_HEIGHT, Obstacle
from armrl.sim.batch import BLOWUP, COLLISION, GOAL, JOINT_LIMIT, NONE, TIMEOUT

# -- packed layouts (columns) ---------------------------------------------------------------------
# body (n, 8): joint offset in the parent's planar frame, placement angle, axis sign, mass,
# mass * centre of mass (x, y), rotational inertia about the joint origin
B_DX, B_DY, B_ANGLE, B_SIGN, B_MASS, B_MCX, B_MCY, B_I0 = range(8)
# cyl (m, 7): joint, axis ends in the joint's planar frame, radius, bounding radius
C_JOINT, C_AX, C_AY, C_BX, C_BY, C_RADIUS, C_BOUND = range(7)
# obs (k, 9): kind, centre, circle radius, box half sizes, cos and sin of the box angle,
# bounding radius
O_KIND, O_CX, O_CY, O_RADIUS, O_HX, O_HY, O_COS, O_SIN, O_BOUND = range(9)
CIRCLE, BOX = 0, 1
# par: the scalars of a control step
(P_DT, P_SUBSTEPS, P_MAX_SPEED, P_POSITION, P_K1, P_K2, P_GX, P_GY, P_GOAL_X, P_GOAL_Y, P_TOL,
 P_MAX_STEPS, P_R_GOAL, P_R_SLOW, P_R_GAIN, P_R_FLOOR, P_R_SPEED, P_R_PENALTY, P_TIP_JOINT,
 P_TIP_X, P_TIP_Y, P_SIZE) = range(22)  # fmt: skip
_BOUND_SLACK = 1e-9  # the bounding-circle rejection stays conservative under rounding
_PLANE_TOL = 1e-9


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

    @classmethod
    def from_arm(cls, arm: Arm) -> PlanarModel:
        """Extract the planar model of an :class:`~armrl.model.arm.Arm` from its Pinocchio model.

        Raises
        ------
        PlanarModelError
            If the collision geometry of a moving link is not a cylinder lying in the
            plane within the obstacles' height (the planar collision model would differ
            from coal's); ``backend="pinocchio"`` simulates such arms.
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
            if g.parentJoint != 0 and not hasattr(g.geometry, "halfLength"):
                raise PlanarModelError(
                    f"{arm.path}: collision geometry '{g.name}' is not a cylinder "
                    "(the compiled planar model has link cylinders only)"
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
        aba_batch(self.pack_bodies(), self.gravity, q2, dq2, tau2, out)
        return out.reshape(shape)

    def frames(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World angle ``phi`` ``(..., n)`` and origin ``(..., n, 2)`` of every planar frame."""
        q = np.asarray(q, dtype=float)
        flat = np.ascontiguousarray(q.reshape(-1, self.n_joints))
        out = np.empty((flat.shape[0], self.n_joints, 5))
        frames_batch(self.pack_bodies(), flat, out)
        out = out.reshape(q.shape + (5,))
        return out[..., 4], out[..., 2:4]

    def points(self, q: np.ndarray, joint: int, local: np.ndarray) -> np.ndarray:
        """World positions ``(..., 2)`` of a point ``local`` ``(2,)`` of body ``joint``."""
        phi, origin = self.frames(q)
        c, s = np.cos(phi[..., joint]), np.sin(phi[..., joint])
        x, y = local
        return origin[..., joint, :] + np.stack([c * x - s * y, s * x + c * y], axis=-1)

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
        distances_batch(self.bodies, self.cyl, self.obs, flat, out)
        return out.reshape(q.shape[:-1] + (len(self.pairs),))

    def first_pairs(self, q: np.ndarray) -> np.ndarray:
        """Index into :attr:`pairs` of the first touching pair of every configuration of a
        ``(B, n)`` batch, ``-1`` where nothing touches, ``(B,)``."""
        flat = np.ascontiguousarray(np.asarray(q, dtype=float).reshape(-1, self.model.n_joints))
        out = np.empty(flat.shape[0], dtype=np.int64)
        first_contact_batch(self.bodies, self.cyl, self.obs, flat, out)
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
        self.model = PlanarModel.from_arm(scene.arm)
        self.checker = PlanarChecker(self.model, scene.obstacles)
        cfg, rc = scene.config, scene.config.reward
        values = {
            P_DT: cfg.sim.dt, P_SUBSTEPS: cfg.sim.substeps, P_MAX_SPEED: cfg.sim.max_speed,
            P_POSITION: 1.0 if mode == "position" else 0.0, P_K1: cfg.pd.k1, P_K2: cfg.pd.k2,
            P_GX: self.model.gravity[0], P_GY: self.model.gravity[1],
            P_GOAL_X: scene.goal[0], P_GOAL_Y: scene.goal[1], P_TOL: cfg.goal.tolerance,
            P_MAX_STEPS: cfg.sim.max_steps, P_R_GOAL: rc.goal, P_R_SLOW: rc.goal_slow,
            P_R_GAIN: rc.collision_gain, P_R_FLOOR: rc.collision_floor,
            P_R_SPEED: rc.speed_limit, P_R_PENALTY: rc.speed_penalty,
            P_TIP_JOINT: self.model.tip_joint, P_TIP_X: self.model.tip[0],
            P_TIP_Y: self.model.tip[1],
        }  # fmt: skip
        par = np.zeros(P_SIZE)
        for key, value in values.items():
            par[key] = value
        self.par = par
        self.limits = np.ascontiguousarray(
            np.stack([self.model.lower, self.model.upper, self.model.effort])
        )
        n = self.model.n_joints
        bound = self.model.effort if mode == "torque" else np.full(n, cfg.sim.max_position_change)
        self.bound = np.ascontiguousarray(bound, dtype=np.float64)
        self.ws = workspace(n)

    def screen_starts(self, q: np.ndarray, goal: np.ndarray, far: float, band: float):
        """:func:`screen_starts` of a C-contiguous ``(B, n)`` batch: ``(ok, unsure)``."""
        c, m = self.checker, self.model
        ok, unsure = np.empty(len(q), dtype=bool), np.empty(len(q), dtype=bool)
        args = (c.bodies, c.cyl, c.obs, m.tip_joint, m.tip, np.asarray(goal, float), far, band)
        screen_starts(*args, q, ok, unsure)
        return ok, unsure

    def kernel_args(self) -> tuple[np.ndarray, ...]:
        """``(bound, par, body, limits, cyl, obs)``: what :func:`step_lanes` needs besides
        the state."""
        c = self.checker
        return self.bound, self.par, c.bodies, self.limits, c.cyl, c.obs

    def step(self, q: np.ndarray, dq: np.ndarray, steps: np.ndarray, action: np.ndarray):
        """One control step of every lane, in place on ``q``, ``dq`` ``(B, n)`` and ``steps``
        ``(B,)``.

        ``action`` ``(B, n)``, C-contiguous float64, is clipped to the actuator bounds in
        place; ``ValueError`` if it holds NaN or infinity (then nothing moves).

        Returns
        -------
        tuple
            ``(reward, event, terminated, truncated, hit_joint, hit_obstacle)``, each ``(B,)``.
        """
        out = step_outputs(q.shape[0])
        control_step(q, dq, steps, action, *self.kernel_args(), self.ws, out)
        return out


# -- kernels --------------------------------------------------------------------------------------
@nb.njit(cache=True, inline="always", error_model="numpy")
def _aba_lane(body, gx, gy, q, dq, tau, ddq, xf, cb, ia, pa, uu, ud, tmp):  # pragma: no cover
    """Planar ABA of one state: ``ddq`` ``(n,)`` from ``q``, ``dq``, ``tau``.

    ``xf`` ``(n, 4)`` (cos, sin, rx, ry of each joint transform), ``cb`` ``(n, 3)`` (velocity
    product accelerations), ``ia`` ``(n, 3, 3)``, ``pa`` ``(n, 3)``, ``uu`` ``(n, 3)``,
    ``ud`` ``(n, 2)`` (``u``, ``D``) and ``tmp`` ``(3, 3)`` are workspace.
    """
    n = body.shape[0]
    vw = 0.0
    vx = 0.0
    vy = 0.0
    for i in range(n):  # pass 1: velocities, bias forces, rigid-body inertias
        sg = body[i, B_SIGN]
        th = body[i, B_ANGLE] + sg * q[i]
        c = np.cos(th)
        s = np.sin(th)
        rx = body[i, B_DX]
        ry = body[i, B_DY]
        xf[i, 0] = c
        xf[i, 1] = s
        xf[i, 2] = rx
        xf[i, 3] = ry
        tx = vx - vw * ry
        ty = vy + vw * rx
        vx = c * tx + s * ty
        vy = -s * tx + c * ty
        wj = sg * dq[i]
        vw = vw + wj
        cb[i, 0] = 0.0
        cb[i, 1] = vy * wj
        cb[i, 2] = -vx * wj
        m = body[i, B_MASS]
        mcx = body[i, B_MCX]
        mcy = body[i, B_MCY]
        i0 = body[i, B_I0]
        hx = -mcy * vw + m * vx
        hy = mcx * vw + m * vy
        pa[i, 0] = vx * hy - vy * hx  # v x* (I v); the angular momentum drops out
        pa[i, 1] = -vw * hy
        pa[i, 2] = vw * hx
        ia[i, 0, 0] = i0
        ia[i, 0, 1] = -mcy
        ia[i, 0, 2] = mcx
        ia[i, 1, 0] = -mcy
        ia[i, 1, 1] = m
        ia[i, 1, 2] = 0.0
        ia[i, 2, 0] = mcx
        ia[i, 2, 1] = 0.0
        ia[i, 2, 2] = m
    for i in range(n - 1, -1, -1):  # pass 2: articulated-body inertias and bias forces
        sg = body[i, B_SIGN]
        u0 = sg * ia[i, 0, 0]
        u1 = sg * ia[i, 1, 0]
        u2 = sg * ia[i, 2, 0]
        d = sg * u0
        u = tau[i] - sg * pa[i, 0]
        uu[i, 0] = u0
        uu[i, 1] = u1
        uu[i, 2] = u2
        ud[i, 0] = u
        ud[i, 1] = d
        if i == 0:
            break
        uud = u / d
        for r in range(3):  # tmp = Ia = IA - U U^T / D
            ur = uu[i, r]
            for k in range(3):
                tmp[r, k] = ia[i, r, k] - ur * uu[i, k] / d
        f0 = (
            pa[i, 0] + tmp[0, 0] * cb[i, 0] + tmp[0, 1] * cb[i, 1] + tmp[0, 2] * cb[i, 2] + u0 * uud
        )
        f1 = (
            pa[i, 1] + tmp[1, 0] * cb[i, 0] + tmp[1, 1] * cb[i, 1] + tmp[1, 2] * cb[i, 2] + u1 * uud
        )
        f2 = (
            pa[i, 2] + tmp[2, 0] * cb[i, 0] + tmp[2, 1] * cb[i, 1] + tmp[2, 2] * cb[i, 2] + u2 * uud
        )
        c = xf[i, 0]
        s = xf[i, 1]
        t1 = s * xf[i, 2] - c * xf[i, 3]
        t2 = c * xf[i, 2] + s * xf[i, 3]
        p = i - 1
        pa[p, 0] += f0 + t1 * f1 + t2 * f2  # X^T pa
        pa[p, 1] += c * f1 - s * f2
        pa[p, 2] += s * f1 + c * f2
        for r in range(3):  # tmp = Ia X
            a0 = tmp[r, 0]
            a1 = tmp[r, 1]
            a2 = tmp[r, 2]
            tmp[r, 0] = a0 + a1 * t1 + a2 * t2
            tmp[r, 1] = a1 * c - a2 * s
            tmp[r, 2] = a1 * s + a2 * c
        for k in range(3):  # IA_parent += X^T (Ia X)
            b0 = tmp[0, k]
            b1 = tmp[1, k]
            b2 = tmp[2, k]
            ia[p, 0, k] += b0 + t1 * b1 + t2 * b2
            ia[p, 1, k] += c * b1 - s * b2
            ia[p, 2, k] += s * b1 + c * b2
    aw = 0.0
    ax = -gx
    ay = -gy
    for i in range(n):  # pass 3: accelerations
        c = xf[i, 0]
        s = xf[i, 1]
        tx = ax - aw * xf[i, 3]
        ty = ay + aw * xf[i, 2]
        ax = c * tx + s * ty + cb[i, 1]
        ay = -s * tx + c * ty + cb[i, 2]
        qdd = (ud[i, 0] - (uu[i, 0] * aw + uu[i, 1] * ax + uu[i, 2] * ay)) / ud[i, 1]
        ddq[i] = qdd
        aw = aw + body[i, B_SIGN] * qdd


@nb.njit(cache=True)
def aba_batch(body, gravity, q, dq, tau, out):  # pragma: no cover
    """Planar ABA of a batch: ``out`` ``(B, n)`` from ``q``, ``dq``, ``tau`` ``(B, n)``."""
    n = body.shape[0]
    xf, cb, ia = np.empty((n, 4)), np.empty((n, 3)), np.empty((n, 3, 3))
    pa, uu, ud, tmp = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 2)), np.empty((3, 3))
    for b in range(q.shape[0]):
        _aba_lane(
            body, gravity[0], gravity[1], q[b], dq[b], tau[b], out[b], xf, cb, ia, pa, uu, ud, tmp
        )


@nb.njit(cache=True, inline="always")
def _frames_lane(body, q, fr):  # pragma: no cover
    """World pose of every planar frame: ``fr[k] = (cos phi, sin phi, x, y, phi)``."""
    phi = 0.0
    c = 1.0
    s = 0.0
    x = 0.0
    y = 0.0
    for k in range(body.shape[0]):
        dx = body[k, B_DX]
        dy = body[k, B_DY]
        x += c * dx - s * dy
        y += s * dx + c * dy
        phi += body[k, B_ANGLE] + body[k, B_SIGN] * q[k]
        c = np.cos(phi)
        s = np.sin(phi)
        fr[k, 0] = c
        fr[k, 1] = s
        fr[k, 2] = x
        fr[k, 3] = y
        fr[k, 4] = phi


@nb.njit(cache=True)
def frames_batch(body, q, out):  # pragma: no cover
    """World poses ``out`` ``(B, n, 5)`` of the planar frames of a batch ``q`` ``(B, n)``."""
    for b in range(q.shape[0]):
        _frames_lane(body, q[b], out[b])


@nb.njit(cache=True, inline="always")
def _point_rect(px, py, cx, cy, ux, uy, hx, hy):  # pragma: no cover
    """Signed distance of a point to a rectangle (centre, unit x axis, half sizes)."""
    dx = px - cx
    dy = py - cy
    lx = abs(dx * ux + dy * uy) - hx
    ly = abs(-dx * uy + dy * ux) - hy
    ox = max(lx, 0.0)
    oy = max(ly, 0.0)
    return np.sqrt(ox * ox + oy * oy) + min(max(lx, ly), 0.0)


@nb.njit(cache=True, inline="always")
def _rect_corners_to(cx, cy, ux, uy, hx, hy, ox, oy, vx, vy, gx, gy):  # pragma: no cover
    """Smallest distance of the corners of rectangle 1 to rectangle 2 (both given by centre,
    unit x axis and half sizes), assuming they do not overlap."""
    best = np.inf
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            px = cx + sx * hx * ux - sy * hy * uy
            py = cy + sx * hx * uy + sy * hy * ux
            d = _point_rect(px, py, ox, oy, vx, vy, gx, gy)
            if d < best:
                best = d
    return best


@nb.njit(cache=True, inline="always")
def _pair_distance(ax, ay, bx, by, radius, obs, k, exact):  # pragma: no cover
    """Signed distance of the footprint of the cylinder ``a``-``b`` (world, radius ``radius``)
    to obstacle ``k``.  Contact is ``<= 0``; with ``exact`` false a positive value is only a
    lower bound (enough for contact tests)."""
    ex = bx - ax
    ey = by - ay
    length = np.sqrt(ex * ex + ey * ey)
    ux = ex / length
    uy = ey / length
    half = 0.5 * length
    cx = ax + 0.5 * ex
    cy = ay + 0.5 * ey
    if obs[k, O_KIND] == CIRCLE:
        return (
            _point_rect(obs[k, O_CX], obs[k, O_CY], cx, cy, ux, uy, half, radius) - obs[k, O_RADIUS]
        )
    vx = obs[k, O_COS]
    vy = obs[k, O_SIN]
    gx = obs[k, O_HX]
    gy = obs[k, O_HY]
    dx = obs[k, O_CX] - cx
    dy = obs[k, O_CY] - cy
    p = abs(ux * vx + uy * vy)  # |uA . uB| = |vA . vB|
    r = abs(-ux * vy + uy * vx)  # |uA . vB| = |vA . uB|
    ov = half + gx * p + gy * r - abs(dx * ux + dy * uy)
    ov = min(ov, radius + gx * r + gy * p - abs(-dx * uy + dy * ux))
    ov = min(ov, gx + half * p + radius * r - abs(dx * vx + dy * vy))
    ov = min(ov, gy + half * r + radius * p - abs(-dx * vy + dy * vx))
    if ov >= 0.0 or not exact:
        return -ov
    d1 = _rect_corners_to(cx, cy, ux, uy, half, radius, obs[k, O_CX], obs[k, O_CY], vx, vy, gx, gy)
    d2 = _rect_corners_to(obs[k, O_CX], obs[k, O_CY], vx, vy, gx, gy, cx, cy, ux, uy, half, radius)
    return min(d1, d2)


@nb.njit(cache=True, inline="always")
def _cyl_world(cyl, i, fr):  # pragma: no cover
    """World ends ``(ax, ay, bx, by)`` of cylinder ``i`` given the frames ``fr``."""
    j = int(cyl[i, C_JOINT])
    c = fr[j, 0]
    s = fr[j, 1]
    ax = fr[j, 2] + c * cyl[i, C_AX] - s * cyl[i, C_AY]
    ay = fr[j, 3] + s * cyl[i, C_AX] + c * cyl[i, C_AY]
    bx = fr[j, 2] + c * cyl[i, C_BX] - s * cyl[i, C_BY]
    by = fr[j, 3] + s * cyl[i, C_BX] + c * cyl[i, C_BY]
    return ax, ay, bx, by


@nb.njit(cache=True, inline="always")
def _apart(cyl, obs, i, k, ax, ay, bx, by, slack):  # pragma: no cover
    """Whether the bounding circles of cylinder ``i`` (axis ``a``-``b``) and obstacle
    ``k`` are more than ``slack`` apart: the broad phase before :func:`_pair_distance`."""
    dx = obs[k, O_CX] - 0.5 * (ax + bx)
    dy = obs[k, O_CY] - 0.5 * (ay + by)
    reach = cyl[i, C_BOUND] + obs[k, O_BOUND] + slack
    return dx * dx + dy * dy > reach * reach


@nb.njit(cache=True, inline="always")
def _first_contact_lane(cyl, obs, fr):  # pragma: no cover
    """Index (cylinder-major) of the first touching pair, or -1."""
    nobs = obs.shape[0]
    for i in range(cyl.shape[0]):
        ax, ay, bx, by = _cyl_world(cyl, i, fr)
        for k in range(nobs):
            if _apart(cyl, obs, i, k, ax, ay, bx, by, _BOUND_SLACK):
                continue
            if _pair_distance(ax, ay, bx, by, cyl[i, C_RADIUS], obs, k, False) <= 0.0:
                return i * nobs + k
    return -1


@nb.njit(cache=True)
def distances_batch(body, cyl, obs, q, out):  # pragma: no cover
    """Signed distances ``out`` ``(B, m * k)`` of every pair, cylinder-major."""
    fr = np.empty((body.shape[0], 5))
    nobs = obs.shape[0]
    for b in range(q.shape[0]):
        _frames_lane(body, q[b], fr)
        for i in range(cyl.shape[0]):
            ax, ay, bx, by = _cyl_world(cyl, i, fr)
            for k in range(nobs):
                out[b, i * nobs + k] = _pair_distance(
                    ax, ay, bx, by, cyl[i, C_RADIUS], obs, k, True
                )


@nb.njit(cache=True)
def first_contact_batch(body, cyl, obs, q, out):  # pragma: no cover
    """First touching pair ``out`` ``(B,)`` of every configuration (-1: none)."""
    fr = np.empty((body.shape[0], 5))
    for b in range(q.shape[0]):
        _frames_lane(body, q[b], fr)
        out[b] = _first_contact_lane(cyl, obs, fr)


@nb.njit(cache=True)
def screen_starts(
    body, cyl, obs, tip_joint, tip, goal, far, band, q, ok, unsure
):  # pragma: no cover
    """Start-state screening of a batch ``q`` ``(B, n)``: ``ok[b]`` when the arm is clear of
    every obstacle and its tip farther than ``far`` from ``goal``; ``unsure[b]`` (and ``ok``
    undecided) when the arm is within ``band`` of contact or the tip within ``band`` of
    ``far``, where the answer is left to the reference checks."""
    fr = np.empty((body.shape[0], 5))
    nobs = obs.shape[0]
    for b in range(q.shape[0]):
        _frames_lane(body, q[b], fr)
        c = fr[tip_joint, 0]
        s = fr[tip_joint, 1]
        ex = fr[tip_joint, 2] + c * tip[0] - s * tip[1] - goal[0]
        ey = fr[tip_joint, 3] + s * tip[0] + c * tip[1] - goal[1]
        r = np.sqrt(ex * ex + ey * ey)
        closest = np.inf
        for i in range(cyl.shape[0]):
            ax, ay, bx, by = _cyl_world(cyl, i, fr)
            for k in range(nobs):
                if _apart(cyl, obs, i, k, ax, ay, bx, by, band):
                    continue
                d = _pair_distance(ax, ay, bx, by, cyl[i, C_RADIUS], obs, k, True)
                closest = min(closest, d)
        unsure[b] = abs(closest) <= band or abs(r - far) <= band
        ok[b] = closest > 0.0 and r > far


@nb.njit(cache=True)
def workspace(n):  # pragma: no cover
    """Scratch arrays of :func:`step_lanes` for an ``n``-joint arm (allocate once, reuse)."""
    return (
        np.empty((n, 4)),  # xf, cb, ia, pa, uu, ud, tmp: the ABA's (see _aba_lane)
        np.empty((n, 3)),
        np.empty((n, 3, 3)),
        np.empty((n, 3)),
        np.empty((n, 3)),
        np.empty((n, 2)),
        np.empty((3, 3)),
        np.empty((n, 5)),  # fr: planar frames
        np.empty(n),  # tau
        np.empty(n),  # ddq
        np.empty(n),  # target: the PD set point
    )


@nb.njit(cache=True)
def step_outputs(nb_lanes):  # pragma: no cover
    """Fresh ``(reward, event, terminated, truncated, hit_joint, hit_obstacle)`` arrays."""
    return (
        np.zeros(nb_lanes),
        np.zeros(nb_lanes, dtype=np.int64),
        np.zeros(nb_lanes, dtype=np.bool_),
        np.zeros(nb_lanes, dtype=np.bool_),
        np.full(nb_lanes, -1, dtype=np.int64),
        np.full(nb_lanes, -1, dtype=np.int64),
    )


@nb.njit(cache=True)
def check_actions(action, active):  # pragma: no cover
    """Raise ``ValueError`` if an active lane's action (every lane's if ``active`` is
    None) holds NaN or infinity."""
    for b in range(action.shape[0]):
        if active is None or active[b]:
            for j in range(action.shape[1]):
                if not np.isfinite(action[b, j]):
                    raise ValueError("action contains NaN or infinity")


@nb.njit(cache=True, inline="always")
def step_lanes(
    q, dq, steps, action, active, bound, par, body, limits, cyl, obs, ws, out
):  # pragma: no cover
    """One control step of the lanes where ``active`` is true (every lane if it is None), in
    place on ``q``, ``dq`` ``(B, n)`` and ``steps`` ``(B,)``; the other lanes are left alone.

    Exactly :meth:`armrl.sim.batch.BatchSim.step` (see the module docstring): in position
    mode the target ``theta + action`` is held over the control period and the PD law
    of Eq. 7, ``tau = k1 (target - theta) - k2 dtheta`` (at the first substep
    ``k1 action - k2 dtheta``), clipped to the effort, is applied at every substep;
    the reward is section 3's schedule (:func:`armrl.sim.batch.reward`).  ``action``
    ``(B, n)`` must be finite (:func:`check_actions`); it is clipped to ``[-bound, bound]``
    in place.  ``ws`` is :func:`workspace` and ``out`` is :func:`step_outputs`, whose
    entries of the active lanes are written.
    """
    reward, event, terminated, truncated, hit_joint, hit_obstacle = out
    xf, cb, ia, pa, uu, ud, tmp, fr, tau, ddq, target = ws
    nb_lanes, n = q.shape
    dt = par[P_DT]
    substeps = int(par[P_SUBSTEPS])
    max_speed = par[P_MAX_SPEED]
    position = par[P_POSITION] != 0.0
    k1 = par[P_K1]
    k2 = par[P_K2]
    gx = par[P_GX]
    gy = par[P_GY]
    tip_joint = int(par[P_TIP_JOINT])
    nobs = obs.shape[0]
    lower = limits[0]
    upper = limits[1]
    effort = limits[2]
    for b in range(nb_lanes):
        if active is not None and not active[b]:
            continue
        for j in range(n):  # np.clip, for finite values
            action[b, j] = min(max(action[b, j], -bound[j]), bound[j])
        qb = q[b]
        dqb = dq[b]
        ev = NONE
        truncated[b] = False
        hit_joint[b] = -1
        hit_obstacle[b] = -1
        if position:
            for j in range(n):
                target[j] = qb[j] + action[b, j]
        else:
            for j in range(n):
                tau[j] = action[b, j]
        for _ in range(substeps):
            if position:
                for j in range(n):  # Eq. 7
                    t = k1 * (target[j] - qb[j]) - k2 * dqb[j]
                    tau[j] = min(max(t, -effort[j]), effort[j])
            _aba_lane(body, gx, gy, qb, dqb, tau, ddq, xf, cb, ia, pa, uu, ud, tmp)
            for j in range(n):
                dqb[j] += ddq[j] * dt
            for j in range(n):
                qb[j] += dt * dqb[j]
            bad = False
            for j in range(n):
                if not abs(dqb[j]) <= max_speed:
                    bad = True
            if bad:  # keep NaN out of the state
                for j in range(n):
                    x = qb[j]
                    if x != x:
                        x = 0.0
                    qb[j] = min(max(x, lower[j]), upper[j])
                    dqb[j] = 0.0
                ev = BLOWUP
                break
            for j in range(n):
                if qb[j] < lower[j] or qb[j] > upper[j]:
                    ev = JOINT_LIMIT
                    hit_joint[b] = j
                    break
            if ev != NONE:
                break
            if nobs > 0:
                _frames_lane(body, qb, fr)
                k = _first_contact_lane(cyl, obs, fr)
                if k >= 0:
                    ev = COLLISION
                    hit_joint[b] = int(cyl[k // nobs, C_JOINT])
                    hit_obstacle[b] = k % nobs
                    break
        steps[b] += 1
        if ev == NONE:
            _frames_lane(body, qb, fr)
            c = fr[tip_joint, 0]
            s = fr[tip_joint, 1]
            ex = fr[tip_joint, 2] + c * par[P_TIP_X] - s * par[P_TIP_Y] - par[P_GOAL_X]
            ey = fr[tip_joint, 3] + s * par[P_TIP_X] + c * par[P_TIP_Y] - par[P_GOAL_Y]
            if np.sqrt(ex * ex + ey * ey) <= par[P_TOL]:
                ev = GOAL
        terminated[b] = ev != NONE
        if ev == NONE and steps[b] >= par[P_MAX_STEPS]:
            ev = TIMEOUT
            truncated[b] = True
        event[b] = ev
        top = 0.0
        total = 0.0
        for j in range(n):
            a = abs(dqb[j])
            total += a
            if a > top:
                top = a
        r = par[P_R_PENALTY] if top > par[P_R_SPEED] else 0.0
        if ev == GOAL:
            r = par[P_R_GOAL] + par[P_R_SLOW] * np.exp(-total)
        elif ev == COLLISION or ev == JOINT_LIMIT:
            r = max(-par[P_R_GAIN] * abs(dqb[max(hit_joint[b], 0)]), par[P_R_FLOOR])
        elif ev == BLOWUP:
            r = par[P_R_FLOOR]
        reward[b] = r


@nb.njit(cache=True, _nrt=False)
def control_step(
    q, dq, steps, action, bound, par, body, limits, cyl, obs, ws, out
):  # pragma: no cover
    """One control step of a batch, in place on ``q``, ``dq`` ``(B, n)`` and ``steps`` ``(B,)``.

    Exactly :meth:`armrl.sim.batch.BatchSim.step` (see the module docstring).  ``action``
    ``(B, n)`` is clipped to ``[-bound, bound]`` in place; if any lane's action holds
    NaN or infinity, ``ValueError`` is raised before any lane moves.  ``ws`` is
    :func:`workspace`; the results go to ``out`` (:func:`step_outputs`).

    Compiled without numba's reference counting (``_nrt=False``: nothing is allocated
    here), which would otherwise cost a third of the time in atomic increments.
    """
    check_actions(action, None)
    step_lanes(q, dq, steps, action, None, bound, par, body, limits, cyl, obs, ws, out)
