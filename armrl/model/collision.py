"""Link-versus-obstacle collision checks with Pinocchio's FCL layer (coal).

Obstacles live in the arm's plane and are extruded along z into prisms tall
enough to meet every link: a circle becomes a ``coal.Cylinder`` on the z axis,
a box a ``coal.Box`` rotated about z, :data:`OBSTACLE_HEIGHT` tall, or taller when
a link's collision geometry reaches farther from the plane (:func:`obstacle_height`).
A link's cylinder lies in the plane, so
its distance to such a prism is the planar distance between the cylinder's
rectangular footprint and the obstacle's outline; ``tests/test_collision.py``
holds the checker against that exact planar distance and against python-fcl.

Any collision shape of a link is checked: cylinders, boxes and spheres as coal's
primitives, meshes (STL, OBJ, DAE, read by assimp and scaled by the URDF's ``scale``)
as the triangles of a ``coal.BVHModelOBBRSS``.  coal tests each triangle against the
solid prism, so a mesh wholly inside an obstacle touches it; a prism cannot lie wholly
inside a closed mesh, since it sticks out above and below every link.  A mesh is a
surface, though: its negative :meth:`CollisionChecker.distances` say that it touches,
not how deep (``tests/test_mesh_collision.py``).  Only cylinders in the plane have a
compiled planar model (:mod:`armrl.sim.planar`); an arm with any other shape is
simulated with this checker, on the Pinocchio backend.

A whole batch of configurations is checked by ``pin.computeCollisionsInParallel``
(one boolean per configuration).  Only the lanes found in collision are then
examined one by one to learn which link hit which obstacle: that is event
handling, not the per-step path.

Two settings of coal's requests are changed from Pinocchio's defaults:

* Every collision request asks for contacts (``enable_contact``), so coal computes
  the penetration (EPA) of overlapping pairs instead of trusting GJK's boolean
  answer alone: with contacts off, coal 3.0 reports *no* collision for a link
  cylinder whose axis passes within ~1e-5 m of a circle's centre, however deep
  the overlap (``tests/test_collision.py::test_axis_through_obstacle_centre``).
  EPA runs only for pairs in contact, which end the trial.
* GJK is not warm-started from the previous query (``enable_cached_gjk_guess``).
  A warm start makes an answer depend on whatever configuration that geometry
  data checked before, in a batch another lane's: near contact
  ``any_collision`` and ``first_contact`` then disagreed, and a lane's result
  depended on its neighbours.  Each check is now a function of ``q`` alone, at
  no measurable cost.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from armrl.model.arm import Arm

OBSTACLE_HEIGHT = 2.0


@dataclass(frozen=True)
class Obstacle:
    """A named obstacle in the arm's plane.

    Attributes
    ----------
    name
        Reported in ``info["hit"]`` when a link touches it.
    kind
        ``"circle"`` or ``"box"``.
    center
        Centre ``(x, y)`` in metres.
    radius
        Circle radius (m); unused for boxes.
    size
        Box side lengths ``(width, height)`` (m) before rotation; unused for circles.
    angle
        Box rotation about z (rad).
    """

    name: str
    kind: str
    center: tuple[float, float]
    radius: float = 0.0
    size: tuple[float, float] = (0.0, 0.0)
    angle: float = 0.0

    def contains(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Whether points ``(..., 2)`` lie within ``margin`` of the obstacle."""
        d = np.asarray(xy, float) - np.asarray(self.center)
        if self.kind == "circle":
            return np.linalg.norm(d, axis=-1) <= self.radius + margin
        c, s = np.cos(self.angle), np.sin(self.angle)
        local = np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)
        outside = np.maximum(np.abs(local) - np.asarray(self.size) / 2, 0.0)
        return np.linalg.norm(outside, axis=-1) <= margin

    def geometry(self, z: float, height: float = OBSTACLE_HEIGHT) -> pin.GeometryObject:
        """The obstacle as a Pinocchio geometry object fixed in the world: a prism
        ``height`` tall (m) centred on the plane ``z``."""
        if self.kind == "circle":
            shape = coal.Cylinder(self.radius, height)
        else:
            shape = coal.Box(self.size[0], self.size[1], height)
        placement = pin.SE3(
            pin.utils.rotate("z", self.angle), np.array([self.center[0], self.center[1], z])
        )
        return pin.GeometryObject(f"obstacle:{self.name}", 0, 0, placement, shape)


def obstacle_height(arm: Arm) -> float:
    """The height (m) of the obstacles' prisms for ``arm``: :data:`OBSTACLE_HEIGHT`, or
    more where a link's collision geometry reaches farther from the arm's plane, so that
    every prism sticks out at least ``OBSTACLE_HEIGHT / 4`` above and below every link.

    A point fixed to a link keeps its distance from the plane as the joints turn (they
    turn about the plane's normal), so the bounding boxes of the geometry at ``q = 0``
    bound it in every configuration.
    """
    rot, pos = arm.joint_frames(np.zeros(arm.n_joints))
    corners = np.array(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij")).reshape(3, 8).T
    reach = 0.0
    for g in arm.collision_model.geometryObjects:
        if g.parentJoint == 0:
            continue
        shape = g.geometry
        shape.computeLocalAABB()
        lo, hi = np.asarray(shape.aabb_local.min_), np.asarray(shape.aabb_local.max_)
        local = (
            g.placement.rotation @ (lo + corners * (hi - lo)).T + g.placement.translation[:, None]
        )
        k = g.parentJoint - 1
        z = pos[k, 2] + rot[k, 2] @ local
        reach = max(reach, float(np.abs(z - arm.plane_z).max()))
    return max(OBSTACLE_HEIGHT, 2 * reach + OBSTACLE_HEIGHT / 2)


def _configure(gd: pin.GeometryData) -> None:
    """Set the requests of every pair: contacts on, no warm start (see the module docstring)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # enable_cached_gjk_guess
        for request in (*gd.collisionRequests, *gd.distanceRequests):
            request.gjk_initial_guess = coal.GJKInitialGuess.DefaultGuess
            request.enable_cached_gjk_guess = False
        for request in gd.collisionRequests:
            request.enable_contact = True


class CollisionChecker:
    """Batched collision checks of an arm against fixed obstacles.

    Parameters
    ----------
    arm
        The arm; its collision geometry is copied, never modified.
    obstacles
        The scene's obstacles.
    threads
        Threads for ``pin.computeCollisionsInParallel``.

    Attributes
    ----------
    pairs
        ``(joint index, obstacle index)`` of every (link shape, obstacle) pair, in the
        order of the arm's collision geometry objects, then of the obstacles.
    height
        The obstacles' prisms' height (m), :func:`obstacle_height`.
    """

    def __init__(self, arm: Arm, obstacles: tuple[Obstacle, ...], threads: int = 1) -> None:
        self.arm, self.obstacles, self.threads = arm, obstacles, threads
        gm = arm.collision_model.copy()
        link_ids = [i for i, g in enumerate(gm.geometryObjects) if g.parentJoint != 0]
        self.link_joint = np.array([gm.geometryObjects[i].parentJoint - 1 for i in link_ids])
        self.height = obstacle_height(arm)
        obstacle_ids = [
            gm.addGeometryObject(o.geometry(arm.plane_z, self.height)) for o in obstacles
        ]
        self.pairs = []  # (link joint index, obstacle index) per collision pair
        for li, gid in zip(self.link_joint, link_ids, strict=True):
            for oi, oid in enumerate(obstacle_ids):
                gm.addCollisionPair(pin.CollisionPair(gid, oid))
                self.pairs.append((int(li), oi))
        self.geometry_model = gm
        self.geometry_data = gm.createData()
        _configure(self.geometry_data)
        self._pool: pin.GeometryPool | None = None

    def any_collision(self, q: np.ndarray) -> np.ndarray:
        """Which configurations of a C-contiguous ``(B, n)`` batch touch an obstacle, ``(B,)``."""
        if not self.pairs:
            return np.zeros(q.shape[0], dtype=bool)
        if self._pool is None:
            self._pool = pin.GeometryPool(self.arm.model, self.geometry_model, max(self.threads, 1))
            self._pool.update(self.geometry_data)  # the requests of _configure
        return np.asarray(
            pin.computeCollisionsInParallel(self.threads, self._pool, q.T, True), dtype=bool
        )

    def first_contact(self, q: np.ndarray) -> tuple[int, int]:
        """For one configuration ``(n,)``: ``(joint index, obstacle index)`` of a touching pair,
        or ``(-1, -1)`` when nothing touches."""
        gm, gd = self.geometry_model, self.geometry_data
        if not self.pairs:
            return -1, -1
        pin.computeCollisions(self.arm.model, self.arm.data, gm, gd, np.asarray(q, float), True)
        for k, result in enumerate(gd.collisionResults):
            if result.isCollision():
                return self.pairs[k]
        return -1, -1

    def distances(self, q: np.ndarray) -> np.ndarray:
        """Signed distances (m) of every (link, obstacle) pair for one configuration, in the
        order of :attr:`pairs`; negative values are penetration depths, except for a mesh
        (a surface of triangles), where they only say that the pair touches."""
        gm, gd = self.geometry_model, self.geometry_data
        pin.computeDistances(self.arm.model, self.arm.data, gm, gd, np.asarray(q, float))
        return np.array([r.min_distance for r in gd.distanceResults])
