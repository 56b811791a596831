"""``armrl scene make``: a scene fitted to any planar arm, docs/scene.md's reasoning made
automatic (:func:`make_scene`); the file it writes explains each choice.

The destination's IK solutions fall in two separate branches where the arm has them
(:func:`choose_destination`); the obstacles block the straight joint-space paths to every
IK representative from at least :data:`TARGET` of random starts (:func:`fit_obstacles`,
:func:`measure`); the time step, trial length and torque limit are fitted to the arm's
inertias (:func:`choose_dynamics`).  The CMAC's velocity range has no scene key.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import json
import math
import os
import textwrap
import tomllib
import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin

from armrl.errors import SceneError
from armrl.learn.tiles import CMACConfig
from armrl.model.arm import Arm, load_arm
from armrl.model.collision import Obstacle
from armrl.model.data import resolve
from armrl.model.plane import describe
from armrl.model.scene import PDConfig, RewardConfig, Scene, scene_from_table
from armrl.sim.batch import BatchSim
from armrl.sim.starts import sample_starts

PERIOD = 0.05  # s: the paper scene's control period (0.005 s x 10)
DT_CHOICES = (0.005, 0.0025, 0.002, 0.001, 0.0005, 0.00025, 0.0002, 0.0001)  # divide PERIOD
SAFETY = 3.5  # the paper scene's dt, 0.005 s, against its undamped bound, 0.0183 s
FRACTIONS = (0.7, 0.6, 0.8, 0.5, 0.4, 0.9, 0.3)  # of the annulus, in the order tried
TOLERANCE = 0.05  # goal tolerance, of the reach (the paper's 0.05 m on 1 m)
TARGET = 0.40  # share of blocked starts wanted: 0.30, with room for other starts' noise
CAPS = (0.45, 0.55, 0.65, 0.8)  # raster shares aimed at in turn, not to make it too hard
MAX_OBSTACLES = 6
CANDIDATES = 180  # seeded candidate obstacles, two circles to a box
GRID = 128  # raster cells per side
MARGIN = 0.05  # rad: IK solutions and starts keep off the joint limits (sim.start_margin)
ALPHA_TORQUE = 10.0  # Nm: Q-TOR's largest torque, the paper's acceleration scale


# -- kinematics in the plane -------------------------------------------------------------------
@dataclass(frozen=True)
class Chain:
    """An arm's kinematics in its plane, ``tip = base + sum_k Rz(phi_k) links[k]`` with
    ``phi = cumsum(sign * q)`` (:mod:`armrl.sim.planar` says why this is exact), and its
    collision footprints as points of the joints' bodies."""

    base: np.ndarray  # the first joint (2,)
    links: np.ndarray  # link vectors at q = 0 (n, 2), zero beyond the tip's body
    sign: np.ndarray  # each joint's turning sense (n,)
    lower: np.ndarray
    upper: np.ndarray
    wrap: np.ndarray  # joints without limits (n,)
    cloud: np.ndarray  # footprint points (m, 2) relative to their joint at q = 0 ...
    cloud_joint: np.ndarray  # ... sorted by that joint (m,)
    lever: np.ndarray  # farthest reach of each joint's distal part (n,), m

    @classmethod
    def from_arm(cls, arm: Arm, spacing: float, interior: float) -> Chain:
        """The chain of ``arm``, the footprints' edges sampled every ``spacing`` m and their
        inside every ``interior`` m; checked against Pinocchio's end effector."""
        n, t = arm.n_joints, arm.tip_joint
        rot0, pos0 = arm.joint_frames(np.zeros(n))
        turn = np.eye(n) * 0.1
        sign = np.sign([(arm.joint_frames(turn[k])[0][k] @ rot0[k].T)[1, 0] for k in range(n)])
        links = np.zeros((n, 2))
        links[:t] = pos0[1 : t + 1, :2] - pos0[:t, :2]
        links[t] = arm.points(np.zeros(n), t, arm.tip_local)[:2] - pos0[t, :2]
        points, joints = [], []
        for g in arm.collision_model.geometryObjects:
            if g.parentJoint > 0:
                local = _shape_points(g.geometry, g.name) @ g.placement.rotation.T
                world = (local + g.placement.translation) @ rot0[g.parentJoint - 1].T
                points.append(_footprint(world[:, :2], spacing, interior))
                joints.append(np.full(len(points[-1]), g.parentJoint - 1))
        if not points:
            raise SceneError(f"{arm.path}: no collision geometry on the moving links")
        order = np.argsort(np.concatenate(joints), kind="stable")
        cloud, cloud_joint = np.concatenate(points)[order], np.concatenate(joints)[order]
        norms = np.linalg.norm(links, axis=1)
        far = [np.linalg.norm(cloud[cloud_joint >= k], axis=1).max() for k in range(n)]
        lever = np.maximum(np.cumsum(norms[::-1])[::-1], far)
        wrap = arm.continuous.copy()
        chain = cls(arm.base_xy, links, sign, arm.lower, arm.upper, wrap, cloud, cloud_joint, lever)
        q = np.random.default_rng(0).uniform(arm.lower, arm.upper, (16, n))
        if not np.allclose(chain.tip(q), arm.end_effector(q), atol=1e-9 * (1 + norms.sum())):
            raise SceneError(f"{arm.path}: the planar kinematics disagree with Pinocchio's")
        return chain

    def frames(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Body angles ``(..., n)``, joint origins ``(..., n, 2)`` and tip ``(..., 2)``."""
        phi = np.cumsum(self.sign * q, axis=-1)
        c, s = np.cos(phi), np.sin(phi)
        vx, vy = self.links[:, 0], self.links[:, 1]
        ends = self.base + np.cumsum(np.stack([c * vx - s * vy, s * vx + c * vy], -1), axis=-2)
        start = np.broadcast_to(self.base, ends[..., :1, :].shape)
        return phi, np.concatenate([start, ends[..., :-1, :]], axis=-2), ends[..., -1, :]

    def tip(self, q: np.ndarray) -> np.ndarray:
        """End effector ``(..., 2)``."""
        return self.frames(q)[2]

    def points(self, q: np.ndarray) -> np.ndarray:
        """Footprint points ``(..., m, 2)`` at ``q``."""
        phi, origins, _ = self.frames(q)
        c, s = np.cos(phi)[..., None], np.sin(phi)[..., None]
        out = np.empty(q.shape[:-1] + self.cloud.shape)
        for k in np.unique(self.cloud_joint):
            at = np.flatnonzero(self.cloud_joint == k)
            part = slice(at[0], at[-1] + 1)
            ux, uy = self.cloud[part, 0], self.cloud[part, 1]
            out[..., part, 0] = origins[..., k, 0, None] + c[..., k, :] * ux - s[..., k, :] * uy
            out[..., part, 1] = origins[..., k, 1, None] + s[..., k, :] * ux + c[..., k, :] * uy
        return out

    def diff(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """``b - a``, the short way round for the joints without limits."""
        d = b - a
        return np.where(self.wrap, (d + np.pi) % (2 * np.pi) - np.pi, d)

    def clip(self, q: np.ndarray, margin: float = MARGIN) -> np.ndarray:
        """``q`` within the limits less ``margin``, or wrapped into ``[-pi, pi)``."""
        wrapped = (q + np.pi) % (2 * np.pi) - np.pi
        return np.where(self.wrap, wrapped, np.clip(q, self.lower + margin, self.upper - margin))

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """Uniform configurations within the limits less :data:`MARGIN` ``(count, n)``."""
        lo = np.where(self.wrap, -np.pi, self.lower + MARGIN)
        return rng.uniform(lo, np.where(self.wrap, np.pi, self.upper - MARGIN), (count, len(lo)))


def _shape_points(shape, name: str) -> np.ndarray:
    """Points ``(k, 3)`` whose convex hull is (or covers) the collision shape."""
    a = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    ring = np.stack([np.cos(a), np.sin(a)], -1)
    h = np.linspace(-1, 1, 9)
    ball = np.concatenate([np.column_stack([ring * math.sqrt(1 - z * z), [z] * 24]) for z in h])
    ends = ((-1,), (1,))
    if isinstance(shape, coal.Sphere):
        return ball * shape.radius
    if isinstance(shape, coal.Capsule):
        return np.concatenate([ball * shape.radius + [0, 0, e[0] * shape.halfLength] for e in ends])
    if isinstance(shape, coal.Cylinder):
        rim = [np.column_stack([ring * shape.radius, [e[0] * shape.halfLength] * 24]) for e in ends]
        return np.concatenate(rim)
    if isinstance(shape, coal.Box):
        return np.array(list(itertools.product((-1, 1), repeat=3))) * shape.halfSide
    if hasattr(shape, "vertices"):  # a mesh: its convex hull, which covers it
        return np.asarray(shape.vertices(), dtype=float).reshape(-1, 3)
    raise SceneError(f"collision geometry '{name}': scene make cannot place obstacles around a "
                     f"{type(shape).__name__}")  # fmt: skip


def _footprint(p: np.ndarray, spacing: float, interior: float) -> np.ndarray:
    """Points of the convex hull of ``p`` (Andrew's monotone chain): its edges every
    ``spacing``, its inside every ``interior``."""

    def half(points: np.ndarray) -> list:
        out: list = []
        for x in points:
            while len(out) >= 2 and np.linalg.det([out[-1] - out[-2], x - out[-2]]) <= 0:
                out.pop()
            out.append(x)
        return out[:-1]

    p = np.unique(np.round(p, 12), axis=0)
    hull = np.array(half(p) + half(p[::-1])) if len(p) >= 3 else p
    edges = np.roll(hull, -1, axis=0) - hull
    out = [hull] + [
        a + np.outer(np.arange(1, k) / k, e)
        for a, e in zip(hull, edges, strict=True)
        for k in [max(1, math.ceil(np.linalg.norm(e) / spacing))]
    ]
    lo, hi = hull.min(0), hull.max(0)
    gx, gy = (np.arange(lo[i] + interior / 2, hi[i], interior) for i in (0, 1))
    grid = np.array(np.meshgrid(gx, gy)).reshape(2, -1).T
    if len(hull) >= 3 and len(grid):
        rel = grid[:, None, :] - hull[None]
        out.append(grid[(edges[:, 0] * rel[..., 1] - edges[:, 1] * rel[..., 0] >= 0).all(1)])
    return np.concatenate(out)


# -- inverse kinematics and its branches -------------------------------------------------------
def solution_set(chain: Chain, goal: np.ndarray, cells: int = 100_000) -> tuple:
    """Every IK solution of ``goal`` on a grid, and the branch of each.

    The tip is the sum of the link vectors: the absolute angles of all links but the two
    longest are sampled on a cyclic grid (``cells`` points in all), and the two longest
    solved in closed form, one solution on each of two sheets (the sign of the angle
    between them).  Grid neighbours (diagonals too) within the limits less :data:`MARGIN`
    are joined, and the two sheets where they meet (the two links aligned); a branch is
    what this joins, so that no path along the solutions leads from one to another.

    Returns
    -------
    q, branch
        Joint angles ``(2 C, n)`` of the grid points of both sheets, and their branch
        ``(2 C,)``: ``-1`` where there is no solution within the limits.
    """
    n = len(chain.sign)
    m = int(np.flatnonzero(np.linalg.norm(chain.links, axis=1) > 0).max()) + 1
    length = np.linalg.norm(chain.links[:m], axis=1)
    offset = np.arctan2(chain.links[:m, 1], chain.links[:m, 0])
    i, j = np.sort(np.argsort(-length, kind="stable")[:2])
    free = [k for k in range(m) if k not in (i, j)]
    res = min(4096, max(8, int(cells ** (1 / len(free))))) if free else 1
    shape = (res,) * len(free) or (1,)
    grid = np.indices(shape).reshape(len(shape), -1).T[:, : len(free)] * (2 * np.pi / res) - np.pi
    psi = np.zeros((grid.shape[0], m))
    psi[:, free] = grid
    w = goal - chain.base - (length[free, None] * np.stack([np.cos(grid), np.sin(grid)], -1)).sum(1)
    cos = (np.sum(w * w, 1) - length[i] ** 2 - length[j] ** 2) / (2 * length[i] * length[j])
    inside, size = np.abs(cos) <= 1, len(w)
    q = np.empty((2, size, n))
    for sheet, sign in enumerate((1.0, -1.0)):
        gamma = sign * np.arccos(np.clip(cos, -1, 1))
        bend = np.arctan2(length[j] * np.sin(gamma), length[i] + length[j] * np.cos(gamma))
        psi[:, i] = np.arctan2(w[:, 1], w[:, 0]) - bend
        psi[:, j] = psi[:, i] + gamma
        rel = chain.sign[:m] * np.diff(psi - offset, axis=1, prepend=0.0)
        rel = (rel + np.pi) % (2 * np.pi) - np.pi  # into the limits if they go beyond +-pi:
        shift = 2 * np.pi * ((rel < chain.lower[:m]) * 1.0 - (rel > chain.upper[:m]))
        q[sheet, :, :m] = np.where(chain.wrap[:m], rel, rel + shift)
        q[sheet, :, m:] = chain.clip(np.zeros(n))[m:]
    within = chain.wrap | (q >= chain.lower + MARGIN) & (q <= chain.upper - MARGIN)
    valid, flat = (inside & within.all(axis=2)).ravel(), np.arange(size).reshape(shape)
    a, b, near = [], [], np.abs(cos) > 1 - 1e-9  # where the sheets meet: the two links aligned
    for d in itertools.product((-1, 0, 1), repeat=len(free) * (res > 1)):
        if d > (0,) * len(d):  # every neighbour once
            x, y = flat.ravel(), np.roll(flat, d, range(len(d))).ravel()
            near[x[~inside[y]]] = near[y[~inside[x]]] = True
            a, b = [*a, x, x + size], [*b, y, y + size]
    a, b = np.concatenate([*a, at := np.flatnonzero(near)]), np.concatenate([*b, at + size])
    a, b = a[valid[a] & valid[b]], b[valid[a] & valid[b]]
    parent = np.arange(2 * size)
    while True:  # union-find by hooking roots and pointer jumping
        low, high = np.minimum(parent[a], parent[b]), np.maximum(parent[a], parent[b])
        if not (apart := low != high).any():
            break
        parent[high[apart]] = low[apart]  # of several writes to one root, any makes progress
        while not (parent[parent] == parent).all():
            parent = parent[parent]
    label = np.unique(np.where(valid, parent, -1), return_inverse=True)[1]
    return q.reshape(-1, n), label - int(not valid.all())


def _representatives(chain: Chain, q: np.ndarray, label: np.ndarray) -> tuple:
    """Up to four solutions of each of the three largest branches holding at least 1 % of
    the solutions (a two-joint arm's branches are points), 0.25 rad off the limits where
    the branch allows, spread by farthest-point sampling from the one farthest from them."""
    sizes = np.bincount(label[label >= 0])
    order = [b for b in np.argsort(-sizes, kind="stable") if sizes[b] >= 0.01 * sizes.sum()][:3]
    reps, owner = [], []
    for rank, b in enumerate(order):
        members = q[label == b][:: max(1, int(sizes[b]) // 2000)]
        room = np.where(chain.wrap, np.pi, np.minimum(members - chain.lower, chain.upper - members))
        room = room.min(axis=1)
        members, room = members[keep := room >= min(0.25, room.max())], room[keep]
        chosen = [int(np.argmax(room))]
        while len(chosen) < min(4, len(members)):
            gap = np.linalg.norm(chain.diff(members[:, None], members[chosen][None]), axis=2)
            chosen.append(int(np.argmax(gap.min(axis=1))))
        reps, owner = reps + list(members[chosen]), owner + [rank] * len(chosen)
    return np.array(reps), np.array(owner), len(order), [int(sizes[b]) for b in order]


@dataclass(frozen=True)
class Destination:
    """The destination and its IK representatives (:func:`choose_destination`)."""

    goal: np.ndarray  # (2,)
    tolerance: float  # m
    fraction: float  # where in the reachable annulus it lies: 0 inner edge, 1 outer
    solutions: np.ndarray  # the representatives (K, n)
    branch: np.ndarray  # the branch of each (K,)
    branches: int  # branches kept (at least 1 % of the solutions)
    sizes: list  # their grid solutions
    found: int  # grid solutions within the limits
    tried: list  # (fraction, branches) of every destination tried


def choose_destination(chain: Chain, inner: float, outer: float, rng) -> Destination:
    """The first destination of :data:`FRACTIONS` (two random directions each) whose IK
    solutions fall in two branches or more (:func:`solution_set`); else the one with most."""
    tol, digits = TOLERANCE * outer, max(4, 4 - math.floor(math.log10(outer)))
    best, tried = None, []
    for f, pair in zip(FRACTIONS, rng.uniform(-np.pi, np.pi, (len(FRACTIONS), 2)), strict=True):
        r = float(np.clip(inner + f * (outer - inner), inner + 2 * tol, outer - 2 * tol))
        for a in pair:
            goal = np.round(chain.base + r * np.array([np.cos(a), np.sin(a)]), digits)
            q, label = solution_set(chain, goal)
            reps, owner, count, sizes = _representatives(chain, q, label)
            tried.append((f, count))
            if count and (best is None or count > best.branches):
                found = int((label >= 0).sum())
                best = Destination(goal, tol, f, reps, owner, count, sizes, found, tried)
            if count >= 2:
                return best
    if best is None:
        raise SceneError("no destination found that the arm reaches within its limits")
    return best


# -- obstacles ---------------------------------------------------------------------------------
def _candidates(chain: Chain, inner: float, outer: float, rng) -> list[Obstacle]:
    """Seeded circles (radius 0.10-0.15 of the reach) and boxes (0.10-0.12 by 0.30-0.45,
    roughly tangential) centred at 0.45-0.95 of the annulus."""
    out, o = [], outer
    for k in range(CANDIDATES):
        a, r = rng.uniform(-np.pi, np.pi), inner + rng.uniform(0.45, 0.95) * (outer - inner)
        c = tuple(float(x) for x in np.round(chain.base + r * np.array([np.cos(a), np.sin(a)]), 4))
        if k % 3:
            out.append(Obstacle(f"c{k}", "circle", c, radius=round(rng.uniform(0.1, 0.15) * o, 4)))
        else:
            size = tuple(round(rng.uniform(*r) * o, 4) for r in ((0.1, 0.12), (0.3, 0.45)))
            turn = round(float(a + rng.uniform(-0.3, 0.3)) % (2 * np.pi), 4)
            out.append(Obstacle(f"b{k}", "box", c, size=size, angle=turn))
    return out


def _hits(points: np.ndarray, obstacles: list[Obstacle], margin: float) -> np.ndarray:
    """Which point sets ``(B, m, 2)`` come within ``margin`` of each obstacle ``(B, P)``."""
    return np.stack([o.contains(points, margin).any(axis=-1) for o in obstacles], axis=-1)


def _paths(chain: Chain, a: np.ndarray, d: np.ndarray, step: float) -> tuple:
    """The path of each configuration, and the configurations ``(P, n)``, along the straight
    joint-space paths ``a -> a + d``, no point of the arm moving more than ``step`` from one
    to the next (at most 400 a path)."""
    m = np.clip(np.ceil(np.abs(d) @ chain.lever / step).astype(int) + 1, 2, 400)
    path = np.repeat(np.arange(len(d)), m)
    t = np.concatenate([np.linspace(0, 1, k) for k in m])[:, None]
    return path, chain.clip(a[path] + t * d[path], margin=0.0)  # wraps; the rest lies inside


def _greedy(pool: list, free: np.ndarray, blocked: np.ndarray, cap: float) -> list[Obstacle]:
    """Obstacles chosen one at a time for the share of free starts whose paths to every
    representative they block, aimed at ``cap`` (overshooting costs twice undershooting),
    then for the mean share of blocked paths: the first two of different kinds, none
    overlapping, half the starts left free, until the share is within 0.03 of ``cap``."""
    chosen, share = [], 0.0
    bound = [o.radius if o.kind == "circle" else math.hypot(*o.size) / 2 for o in pool]
    while len(chosen) < MAX_OBSTACLES and (len(chosen) < 2 or share < cap - 0.03):
        best, key = None, None
        for p, o in enumerate(pool):
            if p in chosen or (len(chosen) == 1 and o.kind == pool[chosen[0]].kind):
                continue
            if any(math.dist(o.center, pool[c].center) < bound[p] + bound[c] for c in chosen):
                continue
            ok = free[:, [*chosen, p]].all(axis=1)
            if ok.mean() >= 0.5:
                hit = blocked[ok][:, :, [*chosen, p]].any(axis=2)
                s = hit.all(axis=1).mean()
                k = (min(s, cap) - 2 * max(s - cap, 0.0), hit.mean())
                if key is None or k > key:
                    best, key, share = p, k, s
        if best is None:
            break
        chosen.append(best)
    return [pool[k] for k in chosen]


def fit_obstacles(chain: Chain, dest: Destination, inner: float, outer: float, rng):
    """``pick(cap)``: a greedy choice (:func:`_greedy`) among seeded candidates clear of the
    representatives, the goal and the base, scored on a raster of the cells the arm sweeps
    on its straight paths from 240 random starts (160 with many representatives)."""
    n_s, reps = (240 if len(dest.solutions) <= 4 else 160), dest.solutions
    starts = chain.sample(rng, 4 * n_s)
    far = np.linalg.norm(chain.tip(starts) - dest.goal, axis=1) > 2 * dest.tolerance
    starts = starts[far][:n_s]
    pool = _candidates(chain, inner, outer, rng)
    pool = [o for o in pool if not o.contains(dest.goal, 3 * dest.tolerance)]
    pool = [o for o in pool if not o.contains(chain.base, 0.1 * outer)]
    extent = float(chain.lever[0] + np.linalg.norm(chain.cloud, axis=1).max()) * 1.02
    cell, lo = 2 * extent / GRID, chain.base - extent
    clear = ~_hits(chain.points(reps), pool, 0.02 * outer + cell).any(axis=0)
    pool = [o for o, c in zip(pool, clear, strict=True) if c]
    if not pool:
        raise SceneError("no obstacle fits without touching the destination's IK solutions")
    centres = lo + cell * (np.indices((GRID, GRID)).reshape(2, -1).T + 0.5)
    masks = np.stack([o.contains(centres, 0.25 * cell) for o in pool], 1).astype(np.float32)
    d = chain.diff(starts[:, None], reps[None]).reshape(-1, len(chain.sign))
    path, q = _paths(chain, np.repeat(starts, len(reps), axis=0), d, 1.5 * cell)
    occ = np.zeros((len(d), GRID * GRID), dtype=np.float32)  # the cells each path sweeps
    for c in range(0, len(q), 20000):
        ij = np.clip(((chain.points(q[c : c + 20000]) - lo) / cell).astype(np.int32), 0, GRID - 1)
        occ[path[c : c + 20000, None], ij[..., 0] * GRID + ij[..., 1]] = 1.0
    blocked = (occ @ masks > 0).reshape(len(starts), len(reps), len(pool))
    free = ~_hits(chain.points(starts), pool, 0.0)
    return lambda cap: _greedy(pool, free, blocked, cap)


@dataclass(frozen=True)
class Measure:
    """Straight joint-space paths from random collision-free starts, by armrl's checks."""

    starts: int  # drawn by armrl.sim.starts.sample_starts
    share: float  # of them, from which the paths to every representative collide ...
    each: np.ndarray  # ... to each representative (K,)
    free: np.ndarray  # whether each representative is collision-free, within limits (K,)
    clearance: float  # smallest distance of a representative to an obstacle (m)


def collides(sim: BatchSim, q: np.ndarray) -> np.ndarray:
    """Which configurations ``(B, n)`` are outside the limits or touch an obstacle (the
    compiled planar checks where the arm allows them, else coal's)."""
    q = np.ascontiguousarray(q)
    checker = sim.stepper.checker if sim.stepper is not None else sim.checker
    return ((q < sim.arm.lower) | (q > sim.arm.upper)).any(axis=1) | checker.any_collision(q)


def measure(scene: Scene, solutions: np.ndarray, starts: int = 600, seed=0) -> Measure:
    """The straight paths of ``scene`` to the IK ``solutions`` ``(K, n)`` from ``starts``
    starts drawn with ``seed`` (:class:`Measure`), sampled every 0.02 of the reach."""
    sim = BatchSim(scene, batch=1)
    chain = Chain.from_arm(scene.arm, 1.0, 1.0)
    q0 = sample_starts(sim, np.random.default_rng(seed), starts)
    d = chain.diff(q0[:, None], solutions[None]).reshape(-1, len(chain.sign))
    path, q = _paths(chain, np.repeat(q0, len(solutions), axis=0), d, 0.02 * chain.lever[0])
    hit = np.zeros(len(d), dtype=bool)
    np.logical_or.at(hit, path, collides(sim, q))
    hit = hit.reshape(starts, len(solutions))
    gap = min(np.min(scene.checker().distances(r)) for r in solutions) if scene.obstacles else 1e9
    return Measure(starts, float(hit.all(1).mean()), hit.mean(0), ~collides(sim, solutions), gap)


# -- dynamics ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Dynamics:
    """Time step, gains, trial length and torque limit, with the numbers behind them."""

    k1: float  # Eq. 7's gains (Nm/rad, Nm s/rad) ...
    k2: float
    scale: float  # ... and their factor against the paper's (1: kept)
    mu: tuple[float, float]  # smallest and largest eigenvalue of M(q)^-1 (1/(kg m^2))
    stiffness: float  # largest eigenvalue of M^-1 (k1 I + dg/dq) (1/s^2)
    bounds: tuple[float, float]  # semi-implicit Euler's stable dt, undamped and damped (s)
    dt: float
    substeps: int  # of a 0.05 s control period
    pole: float  # the slowest PD pole (1/s) ...
    paper_pole: float  # ... and the paper arm's
    max_steps: int
    max_torque: float | None  # sim.max_torque, None when every joint has an effort
    missing: list[str]  # the joints without one ...
    holding: float  # ... their largest gravity torque (Nm) ...
    inertia: float  # ... and inertia about their axis (kg m^2)
    alpha: float  # the paper's acceleration scale (rad/s^2)


def _mass_samples(arm: Arm, rng, count: int = 400) -> list[tuple[np.ndarray, ...]]:
    """``(M, dg/dq, g)`` at ``q = 0`` and ``count`` random configurations (Pinocchio)."""
    model, data, n = arm.model, arm.model.createData(), arm.n_joints
    out = []
    for x in np.vstack([np.zeros(n), rng.uniform(arm.lower, arm.upper, (count, n))]):
        m = pin.crba(model, data, x)
        dg = np.array(pin.computeGeneralizedGravityDerivatives(model, data, x))
        g = pin.computeGeneralizedGravity(model, data, x)
        out.append((np.triu(m) + np.triu(m, 1).T, dg, g))
    return out


def _stability(samples: list, k1: float, k2: float) -> tuple[float, ...]:
    """``(mu_min, mu_max, stiffness, undamped bound, damped bound)`` of Eq. 7's gains:
    semi-implicit Euler on ``ddq = -w^2 q - c dq`` is stable for ``w^2 dt^2 + 2 c dt < 4``."""
    eig = np.array([np.linalg.eigvalsh(m)[[-1, 0]] for m, _, _ in samples])
    mu_min, mu_max, eye = 1 / eig[:, 0].max(), 1 / eig[:, 1].min(), np.eye(len(samples[0][0]))
    w2 = max(np.linalg.eigvals(np.linalg.solve(m, k1 * eye + d)).real.max() for m, d, _ in samples)
    c, w2 = float(k2 * mu_max), float(w2)
    return float(mu_min), float(mu_max), w2, 2 / math.sqrt(w2), (math.sqrt(c * c + 4 * w2) - c) / w2


def _pole(mu: float, k1: float, k2: float) -> float:
    """The slower pole's magnitude of ``s^2 + k2 mu s + k1 mu`` (1/s)."""
    c, w2 = k2 * mu, k1 * mu
    return math.sqrt(w2) if c * c < 4 * w2 else (c - math.sqrt(c * c - 4 * w2)) / 2


@functools.cache
def _paper() -> tuple[float, float, float]:
    """``(mu_max, slowest pole, stretched inertia about joint 1)`` of the paper arm."""
    samples = _mass_samples(load_arm("two_link"), np.random.default_rng(0))
    mu_min, mu_max, *_ = _stability(samples, PDConfig().k1, PDConfig().k2)
    return mu_max, _pole(mu_min, PDConfig().k1, PDConfig().k2), float(samples[0][0][0, 0])


def choose_dynamics(arm: Arm, rng, thinnest: float) -> Dynamics:
    """Time step, gains, trial length and torque limit for ``arm``.

    ``dt``: the largest of :data:`DT_CHOICES` below the undamped stability bound over
    :data:`SAFETY`, below the damped bound, and short enough that a tip at the reward's
    speed limit takes two substeps to cross ``thinnest`` (the narrowest obstacle, m); if
    none is, the paper's gains are scaled to give the stiffest mode the paper arm's.
    ``max_steps``: the paper's 100 times the paper arm's slowest PD pole over this arm's.
    ``max_torque`` (effort-0 joints): twice the largest gravity torque plus the paper's
    acceleration scale (10 Nm on its stretched arm) times the largest inertia.
    """
    samples, (paper_mu, paper_pole, paper_inertia) = _mass_samples(arm, rng), _paper()
    k1, k2, scale = PDConfig().k1, PDConfig().k2, 1.0
    cross = thinnest / (2 * RewardConfig().speed_limit * arm.reach()[1])
    for _ in range(30):
        mu_min, mu_max, stiff, b0, b1 = _stability(samples, k1 * scale, k2 * scale)
        if fits := [d for d in DT_CHOICES if d <= min(b0 / SAFETY, b1, cross)]:
            break
        scale *= min(0.5, paper_mu / mu_max) if scale == 1.0 else 0.5
    else:
        raise SceneError(f"{arm.path}: no time step >= 1e-4 s keeps Eq. 7 stable on this arm")
    k1, k2, dt = k1 * scale, k2 * scale, fits[0]
    pole = _pole(mu_min, k1, k2)
    steps = max(100, min(1000, 10 * math.ceil(10 * paper_pole / pole)))
    missing, alpha = arm.effort <= 0, ALPHA_TORQUE / paper_inertia
    holding, inertia, max_torque = 0.0, 0.0, None
    if missing.any():
        grav = np.array([np.abs(g) for _, _, g in samples]).max(axis=0)[missing]
        diag = np.array([np.diag(m) for m, _, _ in samples]).max(axis=0)[missing]
        holding, inertia = float(grav.max()), float(diag.max())
        top = float((2 * grav + alpha * diag).max())
        e = 10.0 ** (math.floor(math.log10(top)) - 1)
        max_torque = round(math.ceil(top / e - 1e-9) * e, 12)
    names = [arm.joint_names[k] for k in np.flatnonzero(missing)]
    sub = round(PERIOD / dt)
    return Dynamics(k1, k2, scale, (mu_min, mu_max), stiff, (b0, b1), dt, sub, pole, paper_pole,
                    steps, max_torque, names, holding, inertia, alpha)  # fmt: skip


# -- the scene file ----------------------------------------------------------------------------
def _num(x: float) -> str:
    """A TOML float of six significant digits."""
    return repr(float(f"{x:.6g}"))


def _vec(v: Iterable[float], digits: int = 4) -> str:
    return "[" + ", ".join(_num(round(float(x), digits)) for x in v) + "]"


def _file(path: Path, folder: Path) -> str:
    """``path`` relative to ``folder`` if that climbs one level at most, else absolute."""
    rel = os.path.relpath(path.resolve(), folder.resolve())
    return str(path.resolve()) if rel.startswith(os.path.join(os.pardir, os.pardir)) else rel


def _comment(text: str) -> list[str]:
    return textwrap.wrap(text, 92, initial_indent="# ", subsequent_indent="# ")


@dataclass(frozen=True)
class MadeScene:
    """What :func:`make_scene` chose, and the numbers behind it."""

    arm: Arm
    urdf: str  # as the scene names it
    path: Path  # the scene file
    package_dirs: list
    seed: int
    destination: Destination
    obstacles: list[Obstacle]
    dynamics: Dynamics
    measure: Measure | None = None


def _text(m: MadeScene) -> str:
    """The scene file of ``m``, every choice explained in a comment above it."""
    arm, dest, dyn, meas, seed = m.arm, m.destination, m.dynamics, m.measure, m.seed
    (inner, outer), g = arm.reach(), arm.model.gravity.linear
    (mu_min, mu_max), (b0, b1), r = dyn.mu, dyn.bounds, np.linalg.norm(dest.goal - arm.base_xy)
    out = _comment(
        f"A scene fitted to {arm.path.name} by `armrl scene make --seed {seed}` "
        "(armrl/tools/scenemake.py, docs/scene.md); each comment says why its numbers. "
        f"The arm: {arm.n_joints} joints {arm.joint_names}, reach {inner:.4g} m to {outer:.4g} "
        f"m from the base {_vec(arm.base_xy)}; plane: {describe(arm.plane)}; gravity in the "
        f"plane ({g[0]:.4g}, {g[1]:.4g}) m/s^2. CMAC ranges: the learners cover each joint's "
        "limits ([-pi, pi) for joints without limits), read from the arm itself; their "
        f"velocity range, +-{CMACConfig().velocity_range:g} rad/s (agent.cmac.velocity_range), "
        "has no scene key and is left at the learner's default, as the [reward] table keeps "
        "section 3's schedule (its speed limit, 10 rad/s, is the arm's, whatever the arm)."
    )
    out += [f"name = {json.dumps(Path(m.urdf).stem)}", f"urdf = {json.dumps(m.urdf)}"]
    if m.package_dirs:
        dirs = [_file(Path(d), m.path.parent) for d in m.package_dirs]
        out.append(f"package_dirs = {json.dumps(dirs)}")
    out += ["", "[sim]"] + _comment(
        f"Eq. 7 (k1 = {dyn.k1:.4g} Nm/rad, k2 = {dyn.k2:.4g} Nm s/rad) on this arm's mass "
        f"matrix (pin.crba at 401 configurations): M^-1 has eigenvalues {mu_min:.4g} to "
        f"{mu_max:.4g} 1/(kg m^2) and, with gravity's stiffness, lambda_max(M^-1 K) = "
        f"{dyn.stiffness:.4g} 1/s^2. Semi-implicit Euler is stable for dt < 2/sqrt(lambda_max) "
        f"= {b0:.4g} s undamped, dt < {b1:.4g} s with the damping k2 mu_max. dt: the largest "
        f"divisor of the 0.05 s control period below {b0:.4g}/{SAFETY:g} s (the paper scene's "
        "margin: 0.005 s against 0.0183 s; it is at 98 % of its damped bound) and below the "
        "damped bound, short enough that a tip at 10 rad/s takes two substeps to cross the "
        "thinnest obstacle."
    )
    out += [f"dt = {_num(dyn.dt)}", f"substeps = {dyn.substeps}"] + _comment(
        f"Trial length: the slowest PD pole (the largest inertia) is {dyn.pole:.4g} 1/s, the "
        f"paper arm's {dyn.paper_pole:.4g} 1/s: the paper's 100 steps times "
        f"{dyn.paper_pole / dyn.pole:.3g}, never fewer, in tens (at most 1000)."
    )
    out += [f"max_steps = {dyn.max_steps}", "# The world's gravity (the default)."]
    out += [f"gravity = {_vec(arm.gravity)}"]
    if dyn.max_torque is not None:
        out += _comment(
            f"Torque limit of {dyn.missing}, whose URDF gives none (effort 0): per joint, "
            f"twice its largest gravity torque plus {dyn.alpha:.3g} rad/s^2 (the paper's 10 Nm "
            f"on its stretched arm) times its largest inertia, at most 2 x {dyn.holding:.4g} Nm "
            f"+ {dyn.alpha:.3g} x {dyn.inertia:.4g} kg m^2, rounded up to two digits; Eq. 7 "
            f"saturates beyond {dyn.max_torque / dyn.k1:.3g} rad of error."
        ) + [f"max_torque = {_num(dyn.max_torque)}"]
    why = f" times {dyn.scale:.4g}: unscaled, no dt >= 1e-4 s is" if dyn.scale != 1 else ""
    out += ["", "[pd]", f"# Eq. 7: the paper's gains{why or ', kept: dt >= 1e-4 s is'} stable."]
    out += [f"k1 = {_num(dyn.k1)}"]
    out += [f"k2 = {_num(dyn.k2)}", "", "[goal]"] + _comment(
        f"{dest.fraction:g} of the reachable annulus, {r:.4g} m from the base. On a grid of "
        f"the redundant links' angles (the two longest solved in closed form) {dest.found} IK "
        f"solutions lie within the limits, in {dest.branches} branch(es) of {dest.sizes} "
        "(no path along the solutions joins two branches). Tried (fraction, branches): "
        f"{dest.tried}. Representatives (rad), collision-free:"
    )
    for q, b in zip(dest.solutions, dest.branch, strict=True):
        out.append(f"#   branch {b + 1}: {_vec(q)}")
    out += [f"position = {_vec(dest.goal, 6)}", "# 0.05 of the reach: the paper's 0.05 m of 1 m."]
    out += [f"tolerance = {_num(dest.tolerance)}", ""]
    text = (
        f"Obstacles: the fewest (two or more) of a greedy choice among {CANDIDATES} seeded "
        "circles and boxes at 0.45-0.95 of the annulus, clear of the representatives, the goal "
        "and the base, that block the straight joint-space paths from random starts to every "
        f"representative from {TARGET:.0%} of the starts or more."
    )
    if meas is not None:
        text += (
            f" Measured by armrl's collision checks from {meas.starts} collision-free starts "
            f"(armrl.sim.starts): the paths to every representative collide from {meas.share:.1%}"
            f", to each from {', '.join(f'{x:.1%}' for x in meas.each)}; the representatives "
            f"are {'free' if meas.free.all() else 'NOT all free'}, {meas.clearance:.3g} m from "
            "the nearest obstacle."
        )
    out += _comment(text)
    counts: dict[str, int] = {}
    for o in m.obstacles:
        counts[o.kind] = counts.get(o.kind, 0) + 1
        out += ["[[obstacles]]", f'name = "{o.kind}{counts[o.kind]}"', f'kind = "{o.kind}"']
        out.append(f"center = {_vec(o.center)}")
        box = [f"size = {_vec(o.size)}", f"angle = {_num(o.angle)}"]
        out += [f"radius = {_num(o.radius)}"] if o.kind == "circle" else box
    return "\n".join(out) + "\n"


def make_scene(urdf: str | os.PathLike, output: str | os.PathLike,
               package_dirs: Iterable[str | os.PathLike] = (), seed: int = 0,
               starts: int = 600) -> MadeScene:  # fmt: skip
    """Write a scene fitted to the arm ``urdf`` (a file or a packaged arm's name) to
    ``output``; the same ``seed`` writes the same file.

    ``package_dirs`` (the URDF's ``package://`` folders) become the scene's, relative to it
    like the URDF; ``starts`` collision-free starts measure the obstacles (:func:`measure`).

    Raises
    ------
    armrl.SceneError
        If no destination, obstacle or time step fits the arm.
    armrl.URDFError
        For a bad URDF.
    """
    output, dirs = Path(output), [Path(d) for d in package_dirs]
    found = resolve("urdf", urdf)
    packaged = Path(urdf).name == str(urdf) and not Path(urdf).exists() and found.exists()
    name = str(urdf) if packaged else _file(found, output.parent)
    arm = load_arm(found, package_dirs=dirs)
    inner, outer = arm.reach()
    chain = Chain.from_arm(arm, 0.02 * outer, 0.05 * outer)
    dest = choose_destination(chain, inner, outer, np.random.default_rng([seed, 0]))
    pick = fit_obstacles(chain, dest, inner, outer, np.random.default_rng([seed, 1]))
    best = None
    for cap in CAPS:  # the first aim whose measured share is enough
        chosen = pick(cap)
        thinnest = min(2 * o.radius if o.kind == "circle" else min(o.size) for o in chosen)
        dyn = choose_dynamics(arm, np.random.default_rng([seed, 2]), thinnest)
        made = MadeScene(arm, name, output, dirs, seed, dest, chosen, dyn)
        with warnings.catch_warnings():  # the URDF's, said above; the Pinocchio backend's
            warnings.simplefilter("ignore")
            scene = scene_from_table(tomllib.loads(_text(made)), base=output.parent, path=output)
            meas = measure(scene, dest.solutions, starts, [seed, 3])
        score = (bool(meas.free.all()), meas.share >= TARGET, meas.share)
        if best is None or score > best[0]:
            best = (score, dataclasses.replace(made, measure=meas))
        if score[:2] == (True, True):
            break
    best[1].path.write_text(_text(best[1]))
    return best[1]
