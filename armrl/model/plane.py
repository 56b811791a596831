"""The plane an arm moves in, and the frame armrl works in: the *plane frame*.

A planar arm's joint axes are all parallel, along some world direction ``n``.  armrl
expresses everything (joint frames, the scene's obstacles and destination, gravity) in
a frame whose z axis is ``n``, so that the arm moves in that frame's x-y plane and the
planar model of :mod:`armrl.sim.planar` applies unchanged:

- an arm whose axes are along world z (either sign) keeps the world frame: the plane
  frame is the world frame, and nothing changes for the arms armrl writes;
- otherwise the plane frame's z is ``n`` and its y is world +z projected into the plane
  ("up"), so a vertical arm's scene reads as a drawing: x across, y up, and world
  gravity ``(0, 0, -9.81)`` becomes ``(0, -9.81)`` in the plane;
- its origin is the world origin.

:func:`plane_of` finds the frame from Pinocchio's model and :func:`to_plane_frame`
re-expresses the model and its geometry in it.  :class:`armrl.model.arm.Arm` does both
when it loads a URDF and keeps the rotation as ``Arm.plane``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin

from armrl.errors import URDFError

AXIS_TOL = 1e-6  # how far (sine of the angle) two joint axes may be from parallel


def world_axes(model: pin.Model) -> np.ndarray:
    """Every joint's axis in the world frame at the neutral configuration, ``(nv, 3)``."""
    data = model.createData()
    # eigenpy hands a 6 x 1 Jacobian (a one-joint arm) back as a vector
    jac = pin.computeJointJacobians(model, data, pin.neutral(model))
    return np.asarray(jac).reshape(6, model.nv)[3:].T.copy()


def plane_of(model: pin.Model, path: Path) -> np.ndarray:
    """The rotation ``R`` (3 x 3) from world to plane coordinates: ``x_plane = R x_world``.

    Raises
    ------
    armrl.URDFError
        If two joint axes are not parallel, naming both joints and their world axes.
    """
    axes = world_axes(model)
    n = axes[0] / np.linalg.norm(axes[0])
    for k in range(1, len(axes)):
        a = axes[k] / np.linalg.norm(axes[k])
        if np.linalg.norm(np.cross(n, a)) > AXIS_TOL:
            raise URDFError(
                f"{path}: joints '{model.names[1]}' and '{model.names[k + 1]}' turn about "
                f"axes {np.round(n, 6).tolist()} and {np.round(a, 6).tolist()} (world frame), "
                "which are not parallel: the arm is not planar"
            )
    if np.linalg.norm(n[:2]) <= AXIS_TOL:  # along world z: the world frame is the plane frame
        return np.eye(3)
    up = np.array([0.0, 0.0, 1.0]) - n[2] * n  # world z projected into the plane
    if np.linalg.norm(up) <= AXIS_TOL:  # unreachable: n is not along z here
        raise URDFError(f"{path}: cannot orient the arm's plane")
    e2 = up / np.linalg.norm(up)
    e1 = np.cross(e2, n)
    return np.array([e1, e2, n])


def to_plane_frame(
    model: pin.Model, geometries: list[pin.GeometryModel], rotation: np.ndarray
) -> None:
    """Re-express ``model`` and its geometry models in the plane frame, in place.

    Everything the world frame holds directly (the first joint's placement, frames and
    geometry attached to the world) is turned by ``rotation``; what hangs below the first
    joint follows it.  Joint coordinates, and so the dynamics in them, do not change.
    Gravity is not touched: set it in plane coordinates, ``rotation @ g_world``.
    """
    if np.allclose(rotation, np.eye(3)):
        return
    turn = pin.SE3(np.asarray(rotation, dtype=float), np.zeros(3))
    for j in range(1, model.njoints):
        if model.parents[j] == 0:
            model.jointPlacements[j] = turn * model.jointPlacements[j]
    for frame in model.frames:
        if frame.parentJoint == 0 and frame.name != "universe":
            frame.placement = turn * frame.placement
    for geometry in geometries:
        for obj in geometry.geometryObjects:
            if obj.parentJoint == 0:
                obj.placement = turn * obj.placement


def describe(rotation: np.ndarray) -> str:
    """The plane in words: its normal and in-plane axes in world coordinates."""
    if np.allclose(rotation, np.eye(3)):
        return "the world x-y plane (normal world z): plane coordinates are world x, y"
    x, y, n = ((np.round(v, 4) + 0.0).tolist() for v in rotation)  # + 0.0: no -0.0
    return f"normal {n} (world); plane x along world {x}, plane y along world {y}"
