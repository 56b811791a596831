"""Planar serial arms for the tests: their URDF text (``from chains import chain_urdf``),
random obstacles around them (``random_obstacles``) and the exact planar distance of
their links to obstacles (``exact_distances``).

One generator serves ``tests/test_arm.py``, ``tests/test_dynamics.py`` and
``tests/test_planar.py``: every oddity a test needs (centres of mass off the link axis,
turned and raised joint origins, flipped axes, products of inertia, tilted inertial
frames, massless flanges, a tip with mass, point masses, a y-up file, a world mount) is
an explicit keyword.  Random arms draw their values in the test and pass them in, so
the generator itself is deterministic.

Every link collision cylinder of a planar arm lies in the arm's plane and every
obstacle is a prism extruded along z, so the exact signed distance of a (link,
obstacle) pair is the planar signed distance between the link's rectangular footprint
(its axis segment widened by the radius on both sides) and the obstacle's outline: for
a circle, the signed distance of its centre to the rectangle less the radius; for a
box, vertex-to-edge distances when apart and the separating-axis overlap when they
overlap.  It shares no code with coal or :mod:`armrl.sim.planar`, which
``tests/test_collision.py`` and ``tests/test_planar.py`` hold against it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

import armrl
from armrl.model.collision import Obstacle

HALF_PI = "1.5707963267948966"  # repr(math.pi / 2): the quarter turn as exporters write it


def _num(x: float) -> str:
    """``repr`` of ``x`` as a Python float: full precision, no numpy scalar repr."""
    return repr(float(x))


def _vec(x: float, y: float, h: float, up: str) -> str:
    """A vector with in-plane ``(x, y)`` and out-of-plane ``h`` in the file's convention."""
    x, y, h = float(x), float(y), float(h)
    if up == "y":  # the mount turns local y into world z and local z into world -y
        return f"{x!r} {h!r} {-y!r}"
    return f"{x!r} {y!r} {h!r}"


def _each(name: str, values, default, n: int) -> list:
    """``values`` as a list of one entry per joint, or ``n`` copies of ``default``."""
    if values is None:
        return [default] * n
    values = list(values)
    if len(values) != n:
        raise ValueError(f"{name} has {len(values)} entries for {n} joints")
    return values


def chain_urdf(
    lengths: Sequence[float],
    masses: Sequence[float],
    *,
    radius: float = 0.03,
    lower: float = -2.8,
    upper: float = 2.8,
    com: Sequence[Sequence[float]] | None = None,
    yaw: Sequence[float] | None = None,
    z: Sequence[float] | None = None,
    axes: Sequence[str] | None = None,
    products: Sequence[Sequence[float]] | None = None,
    inertial_rpy: Sequence[Sequence[float]] | None = None,
    point_mass: bool = False,
    flange: bool = False,
    tip: bool = True,
    tip_mass: float = 0.0,
    up: str = "z",
    flip: bool = False,
    mount: Sequence[float] | None = None,
) -> str:
    """The URDF text of a planar serial arm stretched out along x.

    Link ``k`` (``link{k+1}``, moved by revolute joint ``joint{k+1}``) is a solid
    cylinder of length ``lengths[k]``, radius ``radius`` and mass ``masses[k]``, its
    collision cylinder lying along the link's x axis from the joint to
    ``lengths[k]``; joint ``k + 1`` sits at the far end of link ``k``.  The base link is
    ``base``; every number is written with ``repr`` (full float precision).

    Vectors marked *plane* below are ``(along, across, height)``: along the link, across
    it in the plane of motion and out of that plane; ``up`` decides how they are
    written in the file.

    Parameters
    ----------
    lengths, masses : sequence of float
        One per link, the same number of each.
    radius : float
        Cylinder radius; the inertia tensor is that of the solid cylinder about its
        centre of mass, ``ixx = m r^2 / 2`` (about the link axis) and
        ``iyy = izz = m (3 r^2 + l^2) / 12``.
    lower, upper : float
        Limits of every joint (rad); effort 50 and velocity 20 are fixed.
    com : sequence of (float, float, float), optional
        Per link: its centre of mass, *plane*, in the link frame.  Default
        ``(lengths[k] / 2, 0, 0)``, the cylinder's middle.
    yaw : sequence of float, optional
        Per joint: rotation of its origin about the file's z axis (``rpy="0 0 yaw"``),
        or about its y axis with ``up="y"`` (``rpy="0 yaw 0"``).  Default 0.
    z : sequence of float, optional
        Per joint: height of its origin out of the plane (``h`` of a *plane* vector).
        Default 0.
    axes : sequence of str, optional
        Per joint: the ``<axis xyz>`` text, written as given (``"0 0 -1"`` flips a
        joint, ``"0 0 2.5"`` is a non-unit axis).  Default ``"0 0 1"``, or ``"0 1 0"``
        with ``up="y"``.
    products : sequence of (float, float, float), optional
        Per link: products of inertia ``(ixy, ixz, iyz)`` in its inertial frame, as
        written in the file (not converted by ``up``).  Default zero.
    inertial_rpy : sequence of (float, float, float), optional
        Per link: ``rpy`` of its inertial frame, as written in the file.  Default zero.
    point_mass : bool
        Write a zero inertia tensor: all of a link's mass sits at its centre of mass.
    flange : bool
        Put a massless fixed link ``flange{k}`` (joint ``weld{k}``) halfway along link
        ``k`` before every joint but the first; the joint's origin is then measured from
        the flange, so the kinematics are unchanged.
    tip : bool
        Weld a link ``tip`` (joint ``tip_joint``) at the far end of the last link.
    tip_mass : float
        Mass of the tip link, at its origin with a 1e-5 inertia about every axis; 0
        leaves the tip without ``<inertial>``.
    up : {"z", "y"}
        The file's convention: ``"z"`` writes the arm moving about the z axes of its
        frames; ``"y"`` about their y axes, hung from a ``world`` link by a mount rolled
        by pi/2 about x (which turns local y into world z), so the arm still moves in
        the world's horizontal plane.
    flip : bool
        Turn the first joint's origin by pi about x (``rpy="pi 0 yaw[0]"``): the arm then
        moves about world -z.  Only with ``up="z"``.
    mount : (float, float, float, float), optional
        ``(x, y, z, yaw)``: hang ``base`` from a ``world`` link by a fixed joint
        ``mount`` at ``xyz="x y z"`` (world coordinates), turned by ``yaw`` about world
        z.  With ``up="y"`` a mount is always written, ``(0, 0, 0, 0)`` by default.

    Returns
    -------
    str
        The URDF document, ending with a newline.

    Raises
    ------
    ValueError
        For an unknown ``up``, a per-joint list whose length is not the number of
        links, ``flip`` with ``up="y"``, ``tip_mass`` without ``tip``, or ``products``
        with ``point_mass``.
    """
    n = len(lengths)
    if up not in ("z", "y"):
        raise ValueError(f"up must be 'z' or 'y', not {up!r}")
    if flip and up == "y":
        raise ValueError("flip is only written for up='z'")
    if tip_mass and not tip:
        raise ValueError("tip_mass needs a tip link")
    if point_mass and products is not None:
        raise ValueError("a point mass has no products of inertia")
    if com is None:
        com = [(length / 2, 0.0, 0.0) for length in lengths]
    com = _each("com", com, None, n)
    yaw, z = _each("yaw", yaw, 0.0, n), _each("z", z, 0.0, n)
    axes = _each("axes", axes, "0 1 0" if up == "y" else "0 0 1", n)
    products = _each("products", products, (0.0, 0.0, 0.0), n)
    inertial_rpy = _each("inertial_rpy", inertial_rpy, (0.0, 0.0, 0.0), n)
    if up == "y" and mount is None:
        mount = (0.0, 0.0, 0.0, 0.0)

    parts = ['<?xml version="1.0"?>', '<robot name="chain">']
    if mount is not None:
        mx, my, mz, turn = mount
        roll = HALF_PI if up == "y" else "0"
        parts += [
            '  <link name="world"/><joint name="mount" type="fixed"><parent link="world"/>',
            f'    <child link="base"/><origin xyz="{_num(mx)} {_num(my)} {_num(mz)}" '
            f'rpy="{roll} 0 {_num(turn)}"/></joint>',
        ]
    parts.append('  <link name="base"/>')
    parent, offset = "base", 0.0
    for k, (length, m) in enumerate(zip(lengths, masses, strict=True)):
        if flange and k > 0:
            parts += [
                f'  <joint name="weld{k}" type="fixed"><parent link="{parent}"/>',
                f'    <child link="flange{k}"/>'
                f'<origin xyz="{_vec(offset / 2, 0, 0, up)}"/></joint>',
                f'  <link name="flange{k}"/>',
            ]
            parent, offset = f"flange{k}", offset / 2
        rpy = f"0 {_num(yaw[k])} 0" if up == "y" else f"0 0 {_num(yaw[k])}"
        if flip and k == 0:
            rpy = f"3.141592653589793 0 {_num(yaw[k])}"
        if point_mass:
            ixx = iyy = 0.0
        else:
            ixx, iyy = m * radius**2 / 2, m * (3 * radius**2 + length**2) / 12
        ixy, ixz, iyz = products[k]
        parts += [
            f'  <joint name="joint{k + 1}" type="revolute">',
            f'    <parent link="{parent}"/><child link="link{k + 1}"/>',
            f'    <origin xyz="{_vec(offset, 0, z[k], up)}" rpy="{rpy}"/>',
            f'    <axis xyz="{axes[k]}"/>',
            f'    <limit lower="{_num(lower)}" upper="{_num(upper)}" effort="50" velocity="20"/>',
            "  </joint>",
            f'  <link name="link{k + 1}">',
            f'    <inertial><origin xyz="{_vec(*com[k], up)}" '
            f'rpy="{" ".join(map(_num, inertial_rpy[k]))}"/><mass value="{_num(m)}"/>',
            f'      <inertia ixx="{_num(ixx)}" ixy="{_num(ixy)}" ixz="{_num(ixz)}" '
            f'iyy="{_num(iyy)}" iyz="{_num(iyz)}" izz="{_num(iyy)}"/>',
            "    </inertial>",
            f'    <collision><origin xyz="{_vec(length / 2, 0, 0, up)}" rpy="0 {HALF_PI} 0"/>',
            f'      <geometry><cylinder radius="{_num(radius)}" length="{_num(length)}"/>'
            "</geometry>",
            "    </collision>",
            "  </link>",
        ]
        parent, offset = f"link{k + 1}", float(length)
    if tip:
        parts += [
            f'  <joint name="tip_joint" type="fixed"><parent link="{parent}"/><child link="tip"/>',
            f'    <origin xyz="{_vec(offset, 0, 0, up)}"/></joint>',
        ]
        if tip_mass:
            parts.append(
                f'  <link name="tip"><inertial><mass value="{_num(tip_mass)}"/>'
                '<inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/>'
                "</inertial></link>"
            )
        else:
            parts.append('  <link name="tip"/>')
    parts.append("</robot>")
    return "\n".join(parts) + "\n"


# -- exact planar distances ---------------------------------------------------------------------
def rectangle(center, half, angle) -> np.ndarray:
    """Corners ``(4, 2)`` (counter-clockwise) of a rectangle."""
    c, s = np.cos(angle), np.sin(angle)
    axes = np.array([[c, s], [-s, c]])
    signs = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float)
    return np.asarray(center, float) + (signs * half) @ axes


def footprint(a: np.ndarray, b: np.ndarray, radius: float) -> np.ndarray:
    """Corners of a planar cylinder's footprint: the segment ``a``-``b`` widened by ``radius``."""
    d = b - a
    length = np.linalg.norm(d)
    return rectangle((a + b) / 2, np.array([length / 2, radius]), np.arctan2(d[1], d[0]))


def point_rect_signed(p: np.ndarray, corners: np.ndarray) -> float:
    """Signed distance of point ``p`` to a rectangle given by its corners (negative inside)."""
    center = corners.mean(axis=0)
    ex, ey = corners[1] - corners[0], corners[3] - corners[0]
    half = np.array([np.linalg.norm(ex), np.linalg.norm(ey)]) / 2
    ux, uy = ex / np.linalg.norm(ex), ey / np.linalg.norm(ey)
    local = np.array([(p - center) @ ux, (p - center) @ uy])
    d = np.abs(local) - half
    return float(np.linalg.norm(np.maximum(d, 0.0)) + min(d.max(), 0.0))


def point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance of point ``p`` to segment ``a``-``b``."""
    d = b - a
    t = np.clip((p - a) @ d / (d @ d), 0.0, 1.0)
    return float(np.linalg.norm(p - a - t * d))


def polygon_signed(pa: np.ndarray, pb: np.ndarray) -> float:
    """Signed distance of two convex polygons ``(k, 2)``: the gap, or minus the penetration.

    Apart, the closest points lie at a vertex of one and an edge of the other.  Overlapping,
    the minimum translation that separates them is along one of the edge normals, where
    it equals the overlap of the projections (separating-axis theorem).
    """
    overlap = np.inf
    for poly in (pa, pb):
        for k in range(len(poly)):
            e = poly[(k + 1) % len(poly)] - poly[k]
            n = np.array([-e[1], e[0]]) / np.linalg.norm(e)
            a, b = pa @ n, pb @ n
            overlap = min(overlap, min(a.max() - b.min(), b.max() - a.min()))
    if overlap <= 0.0:
        gaps = [
            point_segment(v, q[k], q[(k + 1) % len(q)])
            for p, q in ((pa, pb), (pb, pa))
            for v in p
            for k in range(len(q))
        ]
        return float(min(gaps))
    return -float(overlap)


def obstacle_outline_signed(foot: np.ndarray, o: Obstacle) -> float:
    """Exact planar signed distance between a link footprint and an obstacle's outline."""
    if o.kind == "circle":
        return point_rect_signed(np.asarray(o.center), foot) - o.radius
    box = rectangle(o.center, np.asarray(o.size) / 2, o.angle)
    return polygon_signed(foot, box)


def exact_distances(arm: armrl.Arm, obstacles, q: np.ndarray) -> np.ndarray:
    """Exact signed distances of every (cylinder, obstacle) pair, cylinder-major."""
    seg = arm.segments(q)
    out = []
    for k, cyl in enumerate(arm.cylinders):
        foot = footprint(seg[k, 0], seg[k, 1], cyl.radius)
        out.extend(obstacle_outline_signed(foot, o) for o in obstacles)
    return np.array(out)


def random_obstacles(
    rng: np.random.Generator, circles: int, boxes: int, reach: float = 1.0
) -> tuple[Obstacle, ...]:
    """Obstacles scattered over the workspace (centres between 0.15 and ``reach`` from the
    base), sized like the links."""
    out = []
    for k in range(circles + boxes):
        r, phi = rng.uniform(0.15, reach), rng.uniform(-np.pi, np.pi)
        center = (r * np.cos(phi), r * np.sin(phi))
        if k < circles:
            out.append(Obstacle(f"c{k}", "circle", center, radius=rng.uniform(0.03, 0.15)))
        else:
            size = tuple(rng.uniform(0.03, 0.3, size=2))
            out.append(
                Obstacle(f"b{k}", "box", center, size=size, angle=rng.uniform(-np.pi, np.pi))
            )
    return tuple(out)
