"""Write planar-arm URDFs with yourdfpy's model classes: ``armrl urdf make``.

Each link ``k`` is a slender rod of length ``L_k`` and mass ``m_k`` along its
joint frame's x axis, with the inertia of a solid cylinder of radius ``r``
about its centre of mass (``m r^2 / 2`` about the rod, ``m (3 r^2 + L^2) / 12``
across it; for ``r -> 0`` the slender-rod ``m L^2 / 12``), a collision and a
visual cylinder, and a revolute joint about z with limits.  A fixed ``tip``
link marks the end effector.  Numbers are written at full float precision
(``repr``), so a file read back reproduces the model to the last bit.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

import numpy as np
import yourdfpy as yd

_TURN_Y = np.array(
    [[0.0, 0.0, 1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)  # rotation about y by pi/2: cylinder z -> link x


def _origin(x: float, rotate: bool = False) -> np.ndarray:
    t = _TURN_Y.copy() if rotate else np.eye(4)
    t[0, 3] = x
    return t


def planar_arm(
    lengths: Sequence[float],
    masses: Sequence[float],
    radius: float = 0.03,
    limits: Sequence[tuple[float, float]] | None = None,
    effort: float = 100.0,
    velocity: float = 50.0,
    name: str = "planar_arm",
) -> yd.URDF:
    """A planar serial arm as a :class:`yourdfpy.URDF`.

    Parameters
    ----------
    lengths, masses
        Per link, metres and kilograms (all > 0).
    radius
        Radius of every link's cylinder (m).
    limits
        ``(lower, upper)`` per joint in rad; default +-2.8 rad for joint 1 and
        +-2.6 rad for the others (the elbows cannot fold onto their parents).
    effort, velocity
        URDF effort (Nm) and velocity (rad/s) limits of every joint.
    """
    n = len(lengths)
    if n < 1 or len(masses) != n:
        raise ValueError(f"need as many masses as lengths, got {len(masses)} and {n}")
    values = [*lengths, *masses, radius, effort, velocity]
    if not all(math.isfinite(v) and v > 0 for v in values):
        raise ValueError("lengths, masses, radius, effort and velocity must be finite and > 0")
    limits = list(limits) if limits is not None else [(-2.8, 2.8)] + [(-2.6, 2.6)] * (n - 1)
    if len(limits) != n or not all(lo < hi for lo, hi in limits):
        raise ValueError("need one (lower, upper) pair with lower < upper per joint")
    grey = yd.Material(name="grey", color=yd.Color(rgba=np.array([0.5, 0.5, 0.5, 1.0])))
    orange = yd.Material(name="orange", color=yd.Color(rgba=np.array([1.0, 0.5, 0.0, 1.0])))
    base = yd.Link(
        name="base",
        visuals=[
            yd.Visual(
                name="base",
                geometry=yd.Geometry(cylinder=yd.Cylinder(radius=2 * radius, length=2 * radius)),
                material=grey,
            )
        ],
    )
    links, joints = [base], []
    parent, offset = "base", 0.0
    for k, (length, mass) in enumerate(zip(lengths, masses, strict=True), start=1):
        axial = mass * radius**2 / 2
        across = mass * (3 * radius**2 + length**2) / 12
        cylinder = yd.Geometry(cylinder=yd.Cylinder(radius=radius, length=length))
        links.append(
            yd.Link(
                name=f"link{k}",
                inertial=yd.Inertial(
                    origin=_origin(length / 2), mass=mass, inertia=np.diag([axial, across, across])
                ),
                visuals=[
                    yd.Visual(
                        name=f"link{k}",
                        origin=_origin(length / 2, True),
                        geometry=cylinder,
                        material=orange,
                    )
                ],
                collisions=[
                    yd.Collision(
                        name=f"link{k}", origin=_origin(length / 2, True), geometry=cylinder
                    )
                ],
            )
        )
        lo, hi = limits[k - 1]
        joints.append(
            yd.Joint(
                name=f"joint{k}",
                type="revolute",
                parent=parent,
                child=f"link{k}",
                origin=_origin(offset),
                axis=np.array([0.0, 0.0, 1.0]),
                limit=yd.Limit(effort=effort, velocity=velocity, lower=lo, upper=hi),
            )
        )
        parent, offset = f"link{k}", length
    links.append(yd.Link(name="tip"))
    joints.append(
        yd.Joint(name="tip_joint", type="fixed", parent=parent, child="tip", origin=_origin(offset))
    )
    robot = yd.Robot(name=name, links=links, joints=joints, materials=[grey, orange])
    return yd.URDF(robot=robot, build_scene_graph=False, load_meshes=False)


def write_planar_arm(path: str | os.PathLike, *args, **kwargs) -> None:
    """Write :func:`planar_arm` to ``path`` (see there for the arguments)."""
    planar_arm(*args, **kwargs).write_xml_file(str(path))
