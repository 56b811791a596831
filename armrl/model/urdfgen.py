"""Write planar-arm URDFs with yourdfpy's model classes: ``armrl urdf make``.

Each link ``k`` is a slender rod of length ``L_k`` and mass ``m_k`` along its
joint frame's x axis, with the inertia of a solid cylinder of radius ``r``
about its centre of mass (``m r^2 / 2`` about the rod, ``m (3 r^2 + L^2) / 12``
across it; for ``r -> 0`` the slender-rod ``m L^2 / 12``), a collision and a
visual cylinder, and a revolute joint about z with limits.  A fixed ``tip``
link marks the end effector.  Numbers are written at full float precision
(``repr``), so a file read back reproduces the model to the last bit.

:func:`write_mesh_collision` copies an arm with STL meshes as its collision geometry
(:func:`write_cylinder_stl`: triangulated cylinders of the same sizes), the arm of the
mesh-collision tests and of ``armrl bench``'s Pinocchio-fallback case.
"""

from __future__ import annotations

import math
import os
import struct
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path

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


def write_cylinder_stl(
    path: str | os.PathLike, radius: float, length: float, sides: int = 32
) -> Path:
    """Write a closed triangulated cylinder along z, centred at the origin, as binary STL.

    Its ``sides`` vertices on each rim lie on the circle of ``radius``: the mesh is the
    cylinder's inscribed prism, inside it by at most ``radius * (1 - cos(pi / sides))``
    (0.15 mm for 3 cm and 32 sides) and touching it along the edges.

    Parameters
    ----------
    path
        The file written (its folder must exist).
    radius, length
        Of the cylinder (m, > 0).
    sides
        Facets around the axis (>= 3); ``4 * sides`` triangles in all.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    if sides < 3 or not (radius > 0 and length > 0):
        raise ValueError("need sides >= 3 and a positive radius and length")
    phi = 2 * np.pi * np.arange(sides) / sides
    rim = np.stack([radius * np.cos(phi), radius * np.sin(phi)], axis=1)
    lo, hi = -length / 2, length / 2
    triangles = []
    for k in range(sides):
        (ax, ay), (bx, by) = rim[k], rim[(k + 1) % sides]
        a0, b0, a1, b1 = (ax, ay, lo), (bx, by, lo), (ax, ay, hi), (bx, by, hi)
        triangles += [(a0, b0, b1), (a0, b1, a1)]  # the side, counter-clockwise from outside
        triangles += [((0.0, 0.0, hi), a1, b1), ((0.0, 0.0, lo), b0, a0)]  # the caps
    data = bytearray(b"armrl cylinder".ljust(80, b" ") + struct.pack("<I", len(triangles)))
    for tri in triangles:
        corners = np.array(tri)
        normal = np.cross(corners[1] - corners[0], corners[2] - corners[0])
        normal /= np.linalg.norm(normal)
        data += struct.pack("<12f", *normal, *corners.ravel()) + b"\0\0"
    Path(path).write_bytes(bytes(data))
    return Path(path)


def write_mesh_collision(
    urdf: str | os.PathLike, folder: str | os.PathLike, sides: int = 32
) -> Path:
    """Copy a URDF into ``folder`` with every collision cylinder replaced by an STL mesh
    of it (:func:`write_cylinder_stl`), the same arm with mesh collision geometry.

    The meshes are ``folder/<link>_collision<k>.stl``, named by paths relative to the
    copy; everything else (the visuals, the origins) is kept.

    Parameters
    ----------
    urdf
        A URDF file that names no mesh (a relative mesh path would break in the copy).
    folder
        An existing folder: the copy is ``folder/<name of urdf>``.
    sides
        Facets of each mesh around its axis.

    Returns
    -------
    pathlib.Path
        The copy.

    Raises
    ------
    ValueError
        If the URDF names a mesh or has no collision cylinder.
    """
    urdf, folder = Path(urdf), Path(folder)
    root = ET.fromstring(urdf.read_bytes())
    if root.find(".//mesh") is not None:
        raise ValueError(f"{urdf}: names meshes; only a URDF without meshes is copied")
    count = 0
    for link in root.findall("link"):
        for k, geometry in enumerate(link.findall("collision/geometry")):
            cylinder = geometry.find("cylinder")
            if cylinder is None:
                continue
            name = f"{link.get('name')}_collision{k}.stl"
            radius, length = float(cylinder.get("radius")), float(cylinder.get("length"))
            write_cylinder_stl(folder / name, radius, length, sides)
            geometry.remove(cylinder)
            ET.SubElement(geometry, "mesh", filename=name)
            count += 1
    if not count:
        raise ValueError(f"{urdf}: no collision cylinder to replace")
    out = folder / urdf.name
    ET.ElementTree(root).write(out, encoding="unicode", xml_declaration=True)
    return out
