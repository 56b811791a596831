"""Planar serial arms loaded from URDF: :func:`load_arm` and :class:`Arm`.

The URDF is checked twice.  First as XML, before Pinocchio sees it
(:mod:`armrl.model.urdfcheck`), so that every fault a user can make in a file gets a
:class:`~armrl.errors.URDFError` naming the file and the element; Pinocchio then loads
the very mesh files checked (:mod:`armrl.model.packages`).  Then the Pinocchio model is
checked: the joint axes must be parallel (along any direction: the arm's plane,
:mod:`armrl.model.plane`), and every joint must move mass with inertia about its axis.

Dynamics are Pinocchio's ABA (``pin.aba`` for one state,
``pin.abaInParallel`` for a batch); kinematics of a batch are evaluated with
numpy from the model's joint placements and agree with
``pin.forwardKinematics`` to rounding (see ``tests/test_arm.py``).
"""

from __future__ import annotations

import os
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from armrl.errors import URDFError
from armrl.model import packages
from armrl.model.data import packaged_names, resolve
from armrl.model.plane import AXIS_TOL, plane_of, to_plane_frame, world_axes
from armrl.model.urdfcheck import check_structure, parse_xml, unlimit

GRAVITY = (0.0, 0.0, -9.81)  # the world's, m/s^2


@dataclass(frozen=True)
class LinkCylinder:
    """A collision cylinder of a moving link, as seen in the arm's plane.

    Attributes
    ----------
    name
        The Pinocchio geometry object's name.
    joint
        Index (0-based, over the arm's joints) of the joint that moves it.
    start, end
        Ends of the cylinder's axis in the joint's frame, metres ``(3,)``.
    radius
        Cylinder radius in metres.
    """

    name: str
    joint: int
    start: np.ndarray
    end: np.ndarray
    radius: float


def _shape_centre(shape) -> np.ndarray:
    """The centre ``(3,)`` of a coal shape's bounding box in its own frame: the origin for
    a box, a sphere or a cylinder; for a mesh, wherever its vertices lie (a mesh exported
    with the link's frame as its origin, as example-robot-data's are)."""
    shape.computeLocalAABB()
    return (np.asarray(shape.aabb_local.min_) + np.asarray(shape.aabb_local.max_)) / 2


class Arm:
    """A planar serial arm: Pinocchio model, collision geometry and kinematics.

    Parameters
    ----------
    path
        The URDF file.  Prefer :func:`load_arm`.
    gravity
        World gravity ``(3,)`` in m/s^2, world -z by default.  Its part in the arm's
        plane acts on the arm: none for an arm in the horizontal plane, all of it for an
        arm in a vertical one.
    tip_frame
        Name of the frame whose origin is the end effector.  By default the
        frame of a fixed leaf link on the last moving link farthest from the
        last joint; failing that, the far end of the last link's collision
        cylinder; failing that, the centre of its collision shape farthest from
        the last joint (a pendulum's bob).
    package_dirs
        Folders searched first for the packages of ``package://`` mesh URIs, before
        ``ROS_PACKAGE_PATH`` and the installed description packages
        (:func:`armrl.model.packages.package_dirs`).

    Attributes
    ----------
    model, collision_model, visual_model
        Pinocchio's kinematic model and geometry models, in the plane frame.
    plane
        The rotation ``(3, 3)`` from world to plane coordinates (:mod:`armrl.model.plane`):
        the identity for an arm whose axes are along world z.
    gravity
        World gravity ``(3,)``; ``model.gravity`` holds it in plane coordinates.
    n_joints, joint_names, lower, upper, effort, velocity_limit
        The moving joints and their URDF limits, as numpy arrays; an effort or velocity
        of 0 is one the URDF does not give (a scene fills in the effort: ``sim.max_torque``).
    continuous
        ``(n,)`` bool: joints without limits (``continuous``, or revolute with
        ``lower == upper``).  Their angles are kept in ``[-pi, pi)``, the range ``lower``
        and ``upper`` give them; they have no joint-limit events.
    cylinders
        The :class:`LinkCylinder` of every collision cylinder.
    package_dirs
        Every folder searched for ``package://`` URIs, in order.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        gravity=GRAVITY,
        tip_frame: str | None = None,
        package_dirs: Iterable[str | os.PathLike] = (),
    ) -> None:
        self.path = Path(path)
        self.package_dirs = packages.package_dirs(package_dirs)
        root = parse_xml(self.path)
        check_structure(root, self.path, self.package_dirs)
        unlimited = unlimit(root, self.path)
        xml = packages.loadable_xml(root, self.path, self.package_dirs)
        if xml is None and unlimited:
            xml = ET.tostring(root, encoding="unicode")
        kinds = [pin.GeometryType.COLLISION, pin.GeometryType.VISUAL]
        try:
            if xml is None:
                model, collision, visual = pin.buildModelsFromUrdf(
                    str(self.path), str(self.path.parent), geometry_types=kinds
                )
            else:  # its mesh URIs written out as the files checked
                model = pin.buildModelFromXML(xml)
                collision, visual = (
                    pin.buildGeomFromUrdfString(
                        model, xml, kind, package_dirs=[str(self.path.parent)]
                    )
                    for kind in kinds
                )
        except Exception as exc:  # Pinocchio raises plain RuntimeError / ValueError
            raise URDFError(f"{self.path}: Pinocchio cannot load it: {exc}") from None
        self._check_joints(model)
        self.plane = plane_of(model, self.path)  # world -> plane coordinates (armrl.model.plane)
        to_plane_frame(model, [collision, visual], self.plane)
        self.gravity = np.asarray(gravity, dtype=float)  # in the world frame
        model.gravity.linear = self.plane @ self.gravity
        self.model, self.collision_model, self.visual_model = model, collision, visual
        self.data = model.createData()
        self.n_joints = model.nv
        self.joint_names = [model.names[j] for j in range(1, model.njoints)]
        self.lower = model.lowerPositionLimit.copy()
        self.upper = model.upperPositionLimit.copy()
        self.effort = model.effortLimit.copy()
        self.velocity_limit = model.velocityLimit.copy()
        self.continuous = np.array([name in unlimited for name in self.joint_names], dtype=bool)
        self._placements = [model.jointPlacements[j] for j in range(1, model.njoints)]
        self._rot0 = np.array([p.rotation for p in self._placements])
        self._pos0 = np.array([p.translation for p in self._placements])
        self._axes = self._check_planar()
        self.cylinders = self._cylinders()
        self.tip_joint, self.tip_local = self._tip(tip_frame)
        self.plane_z = float(self.joint_frames(np.zeros(self.n_joints))[1][0, 2])
        self._pool: pin.ModelPool | None = None
        if np.any(model.damping != 0) or np.any(model.friction != 0):
            warnings.warn(
                f"{self.path}: joint <dynamics> damping and friction are ignored "
                "(armrl simulates the rigid-body dynamics only)",
                stacklevel=3,
            )

    # -- model checks ---------------------------------------------------------------------------
    def _check_joints(self, model: pin.Model) -> None:
        """One degree of freedom per joint, in one chain (before the plane is found)."""
        if model.nq != model.nv or model.njoints - 1 != model.nv:
            raise URDFError(f"{self.path}: expected one degree of freedom per joint")
        for j in range(1, model.njoints):
            if model.parents[j] != j - 1:
                raise URDFError(f"{self.path}: joints do not form one chain")

    def _check_planar(self) -> np.ndarray:
        """The joints' local axes, checked to be along the plane frame's z; and that each
        joint moves mass with inertia about its axis."""
        model = self.model
        data = model.createData()
        pin.forwardKinematics(model, data, pin.neutral(model))
        axes = []
        for k, w in enumerate(world_axes(model)):
            if abs(abs(w[2]) - 1.0) > AXIS_TOL or np.linalg.norm(w[:2]) > AXIS_TOL:
                raise URDFError(  # plane_of has made every axis parallel to z: a bug if here
                    f"{self.path}: joint '{model.names[k + 1]}' turns about "
                    f"{np.round(w, 6).tolist()} in the plane frame, not about its z"
                )
            # the joint's local axis: the axis rotated back into the joint frame
            axes.append(data.oMi[k + 1].rotation.T @ w)
        inertias = model.inertias
        for j in range(1, model.njoints):
            # rotational inertia of the moved body about the joint's own axis: a point mass
            # off the axis counts, the COM inertia about the joint frame's z does not suffice
            a = axes[j - 1]
            about_axis = float(a @ inertias[j].matrix()[3:, 3:] @ a)
            if inertias[j].mass <= 0 or about_axis <= 1e-12 * inertias[j].mass:
                raise URDFError(
                    f"{self.path}: joint '{model.names[j]}' moves no mass or no "
                    "inertia about its axis"
                )
        return np.array(axes)

    def _cylinders(self) -> list[LinkCylinder]:
        out = []
        for g in self.collision_model.geometryObjects:
            if g.parentJoint == 0 or not hasattr(g.geometry, "halfLength"):
                continue
            half = g.geometry.halfLength
            rot, trans = g.placement.rotation, g.placement.translation
            out.append(
                LinkCylinder(
                    g.name,
                    g.parentJoint - 1,
                    trans - half * rot[:, 2],
                    trans + half * rot[:, 2],
                    float(g.geometry.radius),
                )
            )
        return out

    def _tip(self, tip_frame: str | None) -> tuple[int, np.ndarray]:
        model, last = self.model, self.model.njoints - 1
        if tip_frame is not None:
            if not model.existFrame(tip_frame):
                raise URDFError(f"{self.path}: tip frame '{tip_frame}' does not exist")
            frame = model.frames[model.getFrameId(tip_frame)]
            return frame.parentJoint - 1, frame.placement.translation.copy()
        axis = self._axes[last - 1]  # the last joint's axis, in its own frame

        def off_axis(p: np.ndarray) -> float:  # distance of a point from that axis
            return float(np.linalg.norm(p - (p @ axis) * axis))

        parents = {f.parentFrame for f in model.frames}
        leaves = [
            f
            for i, f in enumerate(model.frames)
            if f.type == pin.FrameType.BODY
            and f.parentJoint == last
            and i not in parents
            and model.frames[f.parentFrame].type == pin.FrameType.FIXED_JOINT
        ]
        if leaves:
            best = max(leaves, key=lambda f: off_axis(f.placement.translation))
            return last - 1, best.placement.translation.copy()
        ends = [
            c.end if off_axis(c.end) >= off_axis(c.start) else c.start
            for c in self.cylinders
            if c.joint == last - 1
        ]
        if not ends:  # any other collision shape: its centre (a pendulum's bob)
            ends = [
                g.placement.act(_shape_centre(g.geometry))
                for g in self.collision_model.geometryObjects
                if g.parentJoint == last
            ]
        if not ends or max(off_axis(p) for p in ends) < 1e-9:
            raise URDFError(
                f"{self.path}: cannot find the end effector: add a fixed tip link "
                "or a collision shape off the last joint's axis to the last link"
            )
        return last - 1, max(ends, key=off_axis).copy()

    # -- kinematics -----------------------------------------------------------------------------
    def joint_frames(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World rotation ``(..., n, 3, 3)`` and origin ``(..., n, 3)`` of every joint frame.

        Parameters
        ----------
        q
            Joint angles, ``(n,)`` or ``(B, n)``.
        """
        q = np.asarray(q, dtype=float)
        batch = q.shape[:-1]
        c, s = np.cos(q), np.sin(q)
        rot = np.empty(batch + (self.n_joints, 3, 3))
        pos = np.empty(batch + (self.n_joints, 3))
        r_prev = np.broadcast_to(np.eye(3), batch + (3, 3))
        p_prev = np.zeros(batch + (3,))
        for k in range(self.n_joints):
            a = self._axes[k]
            skew = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
            rq = (
                np.eye(3)
                + s[..., k, None, None] * skew
                + (1 - c[..., k, None, None]) * (skew @ skew)
            )
            p_prev = p_prev + np.einsum("...ij,j->...i", r_prev, self._pos0[k])
            r_prev = np.einsum("...ij,jk,...kl->...il", r_prev, self._rot0[k], rq)
            rot[..., k, :, :], pos[..., k, :] = r_prev, p_prev
        return rot, pos

    def points(self, q: np.ndarray, joint: int, local: np.ndarray) -> np.ndarray:
        """World positions ``(..., 3)`` of a point fixed in joint ``joint``'s frame."""
        rot, pos = self.joint_frames(q)
        return pos[..., joint, :] + np.einsum("...ij,j->...i", rot[..., joint, :, :], local)

    def end_effector(self, q: np.ndarray) -> np.ndarray:
        """End-effector position in the plane: ``(2,)`` for ``(n,)``, ``(B, 2)`` for ``(B, n)``."""
        return self.points(q, self.tip_joint, self.tip_local)[..., :2]

    def segments(self, q: np.ndarray) -> np.ndarray:
        """Line segments that draw the arm in the plane, ``(..., m, 2, 2)``: the axis of every
        collision cylinder, or, for an arm without cylinders (meshes, boxes, spheres), its
        skeleton from joint to joint and on to the end effector."""
        rot, pos = self.joint_frames(q)
        out = []
        for cyl in self.cylinders:
            r, p = rot[..., cyl.joint, :, :], pos[..., cyl.joint, :]
            a = p + np.einsum("...ij,j->...i", r, cyl.start)
            b = p + np.einsum("...ij,j->...i", r, cyl.end)
            out.append(np.stack([a[..., :2], b[..., :2]], axis=-2))
        if not out:
            tip = self.points(q, self.tip_joint, self.tip_local)
            joints = [pos[..., k, :] for k in range(self.n_joints)] + [tip]
            for a, b in zip(joints[:-1], joints[1:], strict=True):
                out.append(np.stack([a[..., :2], b[..., :2]], axis=-2))
        return np.stack(out, axis=-3)

    def reach(self) -> tuple[float, float]:
        """Inner and outer radius of the reachable annulus about the first joint (no limits)."""
        rot, pos = self.joint_frames(np.zeros(self.n_joints))
        tip = pos[self.tip_joint] + rot[self.tip_joint] @ self.tip_local
        lengths = [
            np.linalg.norm((pos[k + 1] if k + 1 < self.n_joints else tip)[:2] - pos[k, :2])
            for k in range(self.n_joints)
        ]
        outer = float(sum(lengths))
        inner = max(0.0, 2 * max(lengths) - outer)
        return inner, outer

    @property
    def base_xy(self) -> np.ndarray:
        """Position of the first joint in the plane, ``(2,)``."""
        return self._pos0[0, :2].copy()

    # -- dynamics -------------------------------------------------------------------------------
    def forward_dynamics(
        self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, threads: int = 1
    ) -> np.ndarray:
        """Joint accelerations by Pinocchio's articulated-body algorithm (ABA).

        Parameters
        ----------
        q, dq, tau
            Angles (rad), velocities (rad/s) and torques (Nm), each ``(n,)`` or ``(B, n)``.
        threads
            Threads for ``pin.abaInParallel`` on a batch.

        Returns
        -------
        numpy.ndarray
            ``ddq`` of the same shape as ``q``.
        """
        q, dq, tau = (np.asarray(x, dtype=float) for x in (q, dq, tau))
        if q.ndim == 1:
            return pin.aba(self.model, self.data, q, dq, tau).copy()
        out = np.empty_like(q)
        self.aba_batch(
            np.ascontiguousarray(q),
            np.ascontiguousarray(dq),
            np.ascontiguousarray(tau),
            out,
            threads,
        )
        return out

    def aba_batch(
        self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, out: np.ndarray, threads: int = 1
    ) -> None:
        """ABA on C-contiguous ``(B, n)`` arrays, written into ``out`` without copies."""
        if self._pool is None or self._pool.size() < threads:
            self._pool = pin.ModelPool(self.model, max(threads, 1))
        pin.abaInParallel(threads, self._pool, q.T, dq.T, tau.T, out.T)

    def kinetic_energy(self, q: np.ndarray, dq: np.ndarray) -> float:
        """Kinetic energy (J) of one state, by Pinocchio."""
        return float(
            pin.computeKineticEnergy(
                self.model, self.data, np.asarray(q, float), np.asarray(dq, float)
            )
        )

    def __repr__(self) -> str:
        return f"Arm({str(self.path)!r}, joints={self.joint_names})"


def load_arm(
    path: str | os.PathLike,
    gravity=GRAVITY,
    tip_frame: str | None = None,
    package_dirs: Iterable[str | os.PathLike] = (),
) -> Arm:
    """Load a planar serial arm from a URDF file, or a packaged arm by name
    (``"two_link"``, ``"three_link"``: :func:`armrl.model.data.packaged_names`).

    ``package://`` mesh URIs are looked up in ``package_dirs`` first, then in
    ``ROS_PACKAGE_PATH`` and the installed description packages (:class:`Arm`).

    Raises
    ------
    armrl.URDFError
        If the file is missing, malformed or not a planar serial arm, or holds numbers
        no arm has (the limits of :mod:`armrl.model.urdfcheck`: non-finite numbers,
        origins, masses or inertias beyond ``MAX_OFFSET``, ``MAX_MASS``, ``MAX_INERTIA``),
        or a mesh URI that no package folder resolves; the message names the file and
        the fault.
    """
    found = resolve("urdf", path)
    if not found.exists() and found.suffix == "":
        raise URDFError(
            f"{found}: file not found, and no packaged arm has that name "
            f"({', '.join(packaged_names('urdf'))})"
        )
    return Arm(found, gravity=gravity, tip_frame=tip_frame, package_dirs=package_dirs)
