"""Tests of :class:`armrl.model.collision.CollisionChecker`, the FCL (coal) collision layer.

Every link collision cylinder of the planar arm lies in the arm's plane and every
obstacle is a prism extruded along z, so the exact signed distance of a
(link, obstacle) pair is the planar signed distance between the link's
rectangular footprint (its axis segment widened by the radius on both sides)
and the obstacle's outline.  ``tests/chains.py`` implements that planar distance
independently (circle: signed distance of the centre to the rectangle less the
radius; box: vertex-to-edge distances when apart, the separating-axis
overlap when they overlap); this module holds the checker against it, against
python-fcl as a second, independent FCL binding, and on hand-built
boundary cases (just touching, box corners, an obstacle at the link tip).
"""

from __future__ import annotations

import fcl
import numpy as np
import pytest

import armrl
from armrl.model.collision import OBSTACLE_HEIGHT, CollisionChecker, Obstacle

from chains import (
    exact_distances,
    footprint,
    point_rect_signed,
    polygon_signed,
    random_obstacles,
    rectangle,
)

# coal's GJK/EPA (default gjk_tolerance 1e-6) agrees with the exact planar distance to
# 1.0e-6 within 1 cm of contact and to 1.9e-6 at a metre (measured over ~10^4 pairs); box
# pairs are mostly exact to rounding, cylinder-cylinder (circle) pairs carry the error.
NEAR_TOL = 1.5e-6  # |distance| < 1 cm
DIST_TOL = 2.5e-6  # any distance
# coal declares contact once a gap is below its GJK tolerance (1e-6 m): bisected onto the
# boundary of ``any_collision``, configurations lie 0.999e-6 to 1.0000007e-6 m apart
SIGN_BAND = 2e-6  # any_collision may go either way when |distance| is below this
FCL_SKIP = 5e-3  # python-fcl is only accurate to ~2e-3: skip configurations this close


def test_planar_geometry_helpers():
    """The reference itself, on cases worked out by hand."""
    square = rectangle((0, 0), np.array([1.0, 1.0]), 0.0)
    assert point_rect_signed(np.array([3.0, 0.0]), square) == pytest.approx(2.0)
    assert point_rect_signed(np.array([4.0, 5.0]), square) == pytest.approx(5.0)
    assert point_rect_signed(np.array([0.5, 0.0]), square) == pytest.approx(-0.5)
    diamond = rectangle((3.0 + np.sqrt(2), 0.0), np.array([1.0, 1.0]), np.pi / 4)
    assert polygon_signed(square, diamond) == pytest.approx(2.0)
    shifted = rectangle((1.5, 0.2), np.array([1.0, 1.0]), 0.0)
    assert polygon_signed(square, shifted) == pytest.approx(-0.5)
    foot = footprint(np.array([0.0, 0.0]), np.array([2.0, 0.0]), 0.1)
    np.testing.assert_allclose(np.sort(foot[:, 0]), [0, 0, 2, 2], atol=1e-15)
    np.testing.assert_allclose(np.sort(foot[:, 1]), [-0.1, -0.1, 0.1, 0.1], atol=1e-15)


# -- fixtures -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def arm() -> armrl.Arm:
    return armrl.load_scene().arm


def random_q(arm: armrl.Arm, rng: np.random.Generator, count: int) -> np.ndarray:
    return np.ascontiguousarray(rng.uniform(arm.lower, arm.upper, size=(count, arm.n_joints)))


def test_pair_order_matches_cylinders(arm):
    """``pairs`` is cylinder-major, so :func:`exact_distances` lines up with ``distances``."""
    obstacles = random_obstacles(np.random.default_rng(0), 2, 2)
    checker = CollisionChecker(arm, obstacles)
    assert len(arm.cylinders) == arm.n_joints == 2
    assert checker.pairs == [(cyl.joint, oi) for cyl in arm.cylinders for oi in range(4)]


# -- (a) against the exact planar distance ------------------------------------------------------
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_distances_match_exact_planar_distance(arm, seed):
    rng = np.random.default_rng(seed)
    obstacles = random_obstacles(rng, 4, 4)
    checker = CollisionChecker(arm, obstacles)
    qs = random_q(arm, rng, 300)
    got = np.array([checker.distances(q) for q in qs])
    want = np.array([exact_distances(arm, obstacles, q) for q in qs])
    assert (want < 0).sum() > 50 and (want > 0).sum() > 500  # both sides really exercised
    np.testing.assert_allclose(got, want, rtol=0, atol=DIST_TOL)

    hit = checker.any_collision(qs)
    closest = want.min(axis=1)
    clear = np.abs(closest) > SIGN_BAND
    assert clear.mean() > 0.95
    np.testing.assert_array_equal(hit[clear], closest[clear] < 0)


def test_distances_near_contact(arm):
    """Configurations whose closest pair is within a few millimetres of contact."""
    rng = np.random.default_rng(7)
    obstacles = random_obstacles(rng, 3, 3)
    checker = CollisionChecker(arm, obstacles)
    qs = random_q(arm, rng, 1200)
    want = np.array([exact_distances(arm, obstacles, q) for q in qs])
    near = np.abs(want).min(axis=1) < 5e-3
    assert near.sum() >= 100
    got = np.array([checker.distances(q) for q in qs[near]])
    close = np.abs(want[near]) < 1e-2
    np.testing.assert_allclose(got[close], want[near][close], rtol=0, atol=NEAR_TOL)
    np.testing.assert_allclose(got, want[near], rtol=0, atol=DIST_TOL)
    hit = checker.any_collision(np.ascontiguousarray(qs[near]))
    closest = want[near].min(axis=1)
    clear = np.abs(closest) > SIGN_BAND
    np.testing.assert_array_equal(hit[clear], closest[clear] < 0)


@pytest.mark.parametrize("offset", [0.0, 1e-12, 1e-9, 1e-7, 1e-6, 3e-6, 1e-5, 1e-3])
def test_axis_through_obstacle_centre(arm, offset):
    """A link whose axis passes (almost) through a circle's centre is deep inside it.

    Regression: with coal 3.0's default collision request (no contacts), GJK answers
    "no collision" for about half of these when the offset is below ~1e-5 m.
    """
    rng = np.random.default_rng(int(offset * 1e12) % 1000)
    for _ in range(25):
        angle, along, radius = (
            rng.uniform(-np.pi, np.pi),
            rng.uniform(0, 0.5),
            rng.uniform(0.03, 0.15),
        )
        rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        for kind in ("circle", "box"):
            center = tuple(rot @ np.array([along, offset]))
            if kind == "circle":
                o = Obstacle("o", kind, center, radius=radius)
            else:
                o = Obstacle(
                    "o", kind, center, size=(radius, 2 * radius), angle=rng.uniform(-np.pi, np.pi)
                )
            q = np.array([angle, 2.5])
            checker = CollisionChecker(arm, (o,))
            assert exact_distances(arm, (o,), q)[0] < -0.01
            assert checker.any_collision(q[None])[0]
            assert checker.first_contact(q) == (0, 0)


def test_contact_after_a_near_miss(arm):
    """Regression: GJK warm-started from a near miss must still see the next contact."""
    obstacle = Obstacle(
        "c", "circle", (-0.06684932884382871, 0.13926180408530106), radius=0.12564833145024554
    )
    near_miss = np.array([0.04352452, 1.93096476])
    contact = np.array([-2.4638707982041717, -0.24419442158844573])
    assert 1e-3 < exact_distances(arm, (obstacle,), near_miss)[0] < 2e-3
    assert -2e-4 < exact_distances(arm, (obstacle,), contact)[0] < -1.9e-4
    checker = CollisionChecker(arm, (obstacle,))
    assert checker.first_contact(near_miss) == (-1, -1)
    assert checker.first_contact(contact) == (0, 0)
    assert not checker.any_collision(near_miss[None])[0]
    assert checker.any_collision(contact[None])[0]
    both = np.ascontiguousarray([near_miss, contact] * 3)
    np.testing.assert_array_equal(checker.any_collision(both), [False, True] * 3)


def boundary_configurations(checker, arm, rng, count) -> np.ndarray:
    """Configurations bisected onto contact (to 1e-13 of the path): the hardest calls."""
    out = []
    while len(out) < count:
        a, b = random_q(arm, rng, 2)
        hit = checker.any_collision(np.ascontiguousarray([a, b]))
        if hit[0] or not hit[1]:
            continue
        lo, hi = 0.0, 1.0
        while hi - lo > 1e-13:
            mid = (lo + hi) / 2
            if checker.any_collision((a + mid * (b - a))[None])[0]:
                hi = mid
            else:
                lo = mid
        out += [a + lo * (b - a), a + hi * (b - a)]
    return np.ascontiguousarray(out)


def test_answers_do_not_depend_on_history(arm):
    """A check is a function of ``q`` alone: not of the configurations checked before it.

    Regression: coal warm-starts GJK from the previous query of the same geometry data
    by default; at contact, a lane's answer then depended on its neighbours in the batch
    and ``first_contact`` could disagree with ``any_collision``.
    """
    rng = np.random.default_rng(4)
    obstacles = random_obstacles(rng, 3, 3)
    edge = boundary_configurations(CollisionChecker(arm, obstacles), arm, rng, 60)
    noise = random_q(arm, rng, len(edge))
    alone = np.array([CollisionChecker(arm, obstacles).any_collision(q[None])[0] for q in edge])
    assert 0 < alone.sum() < len(edge)
    checker = CollisionChecker(arm, obstacles, threads=3)
    mixed = np.ascontiguousarray(np.stack([noise, edge], axis=1).reshape(-1, 2))
    np.testing.assert_array_equal(checker.any_collision(mixed)[1::2], alone)
    np.testing.assert_array_equal(checker.any_collision(edge[::-1])[::-1], alone)
    contact = []
    for q, other in zip(edge, noise, strict=True):
        checker.first_contact(other)
        checker.distances(other)
        contact.append(checker.first_contact(q)[0] >= 0)
    np.testing.assert_array_equal(contact, alone)


def test_contact_boundary_lies_within_gjk_tolerance(arm):
    """Where ``any_collision`` switches, the exact gap is coal's tolerance: ~1e-6 m."""
    rng = np.random.default_rng(8)
    obstacles = random_obstacles(rng, 3, 3)
    checker = CollisionChecker(arm, obstacles)
    edge = boundary_configurations(checker, arm, rng, 30)
    gap = np.array([exact_distances(arm, obstacles, q).min() for q in edge])
    assert (gap > 0).all() and (gap < SIGN_BAND).all()


def test_first_contact_is_a_touching_pair(arm):
    rng = np.random.default_rng(11)
    obstacles = random_obstacles(rng, 3, 3)
    checker = CollisionChecker(arm, obstacles)
    qs = random_q(arm, rng, 300)
    seen = 0
    for q in qs:
        want = exact_distances(arm, obstacles, q)
        if np.abs(want).min() < SIGN_BAND:
            continue
        joint, obstacle = checker.first_contact(q)
        if want.min() > 0:
            assert (joint, obstacle) == (-1, -1)
        else:
            seen += 1
            k = checker.pairs.index((joint, obstacle))
            assert want[k] < 0
            # the first pair in order that touches
            assert k == int(np.flatnonzero(want < 0)[0])
    assert seen > 30


# -- (b) against python-fcl ---------------------------------------------------------------------
def _fcl_rotation_z_to(axis: np.ndarray) -> np.ndarray:
    """A rotation taking the z axis to the horizontal unit vector ``axis``."""
    x = np.array([0.0, 0.0, 1.0])  # the old z axis becomes ``axis``; world z becomes ``-x``
    z = np.array([axis[0], axis[1], 0.0])
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def fcl_link_objects(arm: armrl.Arm, q: np.ndarray) -> list[fcl.CollisionObject]:
    seg = arm.segments(q)
    out = []
    for k, cyl in enumerate(arm.cylinders):
        a, b = seg[k]
        length = float(np.linalg.norm(b - a))
        rot = _fcl_rotation_z_to((b - a) / length)
        center = np.array([*(a + b) / 2, arm.plane_z])
        out.append(
            fcl.CollisionObject(fcl.Cylinder(cyl.radius, length), fcl.Transform(rot, center))
        )
    return out


def fcl_obstacle(o: Obstacle, z: float) -> fcl.CollisionObject:
    c, s = np.cos(o.angle), np.sin(o.angle)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    if o.kind == "circle":
        shape = fcl.Cylinder(o.radius, OBSTACLE_HEIGHT)
    else:
        shape = fcl.Box(o.size[0], o.size[1], OBSTACLE_HEIGHT)
    return fcl.CollisionObject(shape, fcl.Transform(rot, np.array([*o.center, z])))


def test_rotation_helper():
    rot = _fcl_rotation_z_to(np.array([np.cos(0.3), np.sin(0.3)]))
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(rot) == pytest.approx(1.0)
    np.testing.assert_allclose(rot[:, 2], [np.cos(0.3), np.sin(0.3), 0.0], atol=1e-15)


@pytest.mark.parametrize("seed", [21, 22])
def test_collisions_match_python_fcl(arm, seed):
    rng = np.random.default_rng(seed)
    obstacles = random_obstacles(rng, 4, 4)
    checker = CollisionChecker(arm, obstacles)
    fcl_obstacles = [fcl_obstacle(o, arm.plane_z) for o in obstacles]
    qs = random_q(arm, rng, 400)
    want = np.array([exact_distances(arm, obstacles, q) for q in qs])
    keep = np.abs(want).min(axis=1) > FCL_SKIP
    qs = np.ascontiguousarray(qs[keep])
    oracle = np.zeros((len(qs), len(checker.pairs)), dtype=bool)
    for i, q in enumerate(qs):
        links = fcl_link_objects(arm, q)
        for k, (li, oi) in enumerate(checker.pairs):
            n = fcl.collide(
                links[li], fcl_obstacles[oi], fcl.CollisionRequest(), fcl.CollisionResult()
            )
            oracle[i, k] = n > 0
    # the oracle itself agrees with the exact planar distance ...
    np.testing.assert_array_equal(oracle, want[keep] < 0)
    # ... and with the checker, lane by lane and pair by pair
    assert 30 < oracle.any(axis=1).sum() < len(qs) - 30
    np.testing.assert_array_equal(checker.any_collision(qs), oracle.any(axis=1))
    for i in np.flatnonzero(oracle.any(axis=1))[:40]:
        joint, obstacle = checker.first_contact(qs[i])
        assert oracle[i, checker.pairs.index((joint, obstacle))]


# -- (c) boundary cases -------------------------------------------------------------------------
R = 0.1
EPS = 1e-4


def _single(arm, obstacle: Obstacle, q=(0.0, 0.0)) -> tuple[CollisionChecker, np.ndarray]:
    return CollisionChecker(arm, (obstacle,)), np.array([q], dtype=float)


@pytest.mark.parametrize("gap", [EPS, -EPS])
def test_circle_just_touching_link_side(arm, gap):
    # at q = 0 link 1 spans x in [0, 0.5], y in [-0.03, 0.03]
    r = arm.cylinders[0].radius
    checker, q = _single(arm, Obstacle("c", "circle", (0.25, r + R + gap), radius=R))
    assert checker.any_collision(q)[0] == (gap < 0)
    np.testing.assert_allclose(checker.distances(q[0])[0], gap, atol=DIST_TOL)
    assert checker.first_contact(q[0]) == ((0, 0) if gap < 0 else (-1, -1))


@pytest.mark.parametrize("gap", [EPS, -EPS])
def test_box_corner_against_link_side(arm, gap):
    # a square turned by 45 degrees points a corner at the top face of link 1
    r, side = arm.cylinders[0].radius, 0.1
    center = (0.3, r + side / np.sqrt(2) + gap)
    checker, q = _single(arm, Obstacle("b", "box", center, size=(side, side), angle=np.pi / 4))
    assert checker.any_collision(q)[0] == (gap < 0)
    np.testing.assert_allclose(checker.distances(q[0])[0], gap, atol=DIST_TOL)


@pytest.mark.parametrize("gap", [EPS, -EPS])
def test_box_corner_against_link_corner(arm, gap):
    # an axis-aligned box whose corner faces the footprint corner (1, r) of link 2 diagonally
    r, side = arm.cylinders[1].radius, 0.1
    center = (1.0 + side / 2 + gap / np.sqrt(2), r + side / 2 + gap / np.sqrt(2))
    box = Obstacle("b", "box", center, size=(side, side))
    checker, q = _single(arm, box)
    want = exact_distances(arm, (box,), q[0])
    # apart the corners are ``gap`` away; overlapping, a square of side |gap|/sqrt(2) is shared
    assert want[0] > 0.4 and want[1] == pytest.approx(gap if gap > 0 else gap / np.sqrt(2))
    assert checker.any_collision(q)[0] == (gap < 0)
    np.testing.assert_allclose(checker.distances(q[0]), want, atol=DIST_TOL)


@pytest.mark.parametrize("kind", ["circle", "box"])
def test_obstacle_at_link_tip(arm, kind):
    """An obstacle centred on the end effector touches link 2 only (the cylinder ends there)."""
    q = np.array([[0.4, 0.9]])
    tip = arm.end_effector(q[0])
    np.testing.assert_allclose(tip, arm.segments(q[0])[1, 1], atol=1e-12)
    if kind == "circle":
        obstacle = Obstacle("tip", kind, tuple(tip), radius=0.02)
    else:
        obstacle = Obstacle("tip", kind, tuple(tip), size=(0.03, 0.03), angle=0.7)
    checker = CollisionChecker(arm, (obstacle,))
    assert checker.any_collision(q)[0]
    assert checker.first_contact(q[0]) == (1, 0)
    d = checker.distances(q[0])
    assert d[0] > 0.1 and d[1] < 0
    np.testing.assert_allclose(d, exact_distances(arm, (obstacle,), q[0]), atol=DIST_TOL)


@pytest.mark.parametrize("gap", [EPS, -EPS])
def test_circle_beyond_flat_end_cap(arm, gap):
    """The link cylinder ends flat at the tip: no hemispherical cap, no extra reach."""
    checker, q = _single(arm, Obstacle("c", "circle", (1.0 + R + gap, 0.0), radius=R))
    assert checker.any_collision(q)[0] == (gap < 0)
    np.testing.assert_allclose(checker.distances(q[0])[1], gap, atol=DIST_TOL)
    # at the footprint's corner (1, r) the flat end is what matters, not a rounded cap
    r = arm.cylinders[1].radius
    corner = Obstacle(
        "k", "circle", (1.0 + (R + gap) / np.sqrt(2), r + (R + gap) / np.sqrt(2)), radius=R
    )
    checker, q = _single(arm, corner)
    assert checker.any_collision(q)[0] == (gap < 0)
    np.testing.assert_allclose(checker.distances(q[0])[1], gap, atol=DIST_TOL)


def test_first_contact_names_joint_and_obstacle(arm):
    r = arm.cylinders[0].radius
    obstacles = (
        Obstacle("far", "circle", (-0.8, -0.3), radius=0.1),
        Obstacle("near_link1", "circle", (0.25, -(r + R - EPS)), radius=R),
        Obstacle("near_link2", "box", (0.9, 0.35), size=(0.2, 0.2)),
    )
    checker = CollisionChecker(arm, obstacles)
    # stretched along x, link 1 grazes near_link1 and nothing else touches
    d = exact_distances(arm, obstacles, np.zeros(2))
    assert np.flatnonzero(d < 0).tolist() == [1]
    assert checker.first_contact(np.zeros(2)) == (0, 1)
    assert checker.first_contact(np.array([0.0, 1.5])) == (0, 1)
    # link 1 turned away from its obstacle, link 2 pointing along +x into the box
    q = np.array([0.5, -0.5])
    d = exact_distances(arm, obstacles, q)
    assert np.flatnonzero(d < 0).tolist() == [5] and checker.pairs[5] == (1, 2)
    assert checker.first_contact(q) == (1, 2)
    assert obstacles[checker.first_contact(q)[1]].name == "near_link2"
    # both at once: the first pair in order, link 1's
    q = np.array([0.0, 0.62])
    d = exact_distances(arm, obstacles, q)
    assert np.flatnonzero(d < 0).tolist() == [1, 5]
    assert checker.first_contact(q) == (0, 1)
    free = np.array([2.0, 0.0])
    assert exact_distances(arm, obstacles, free).min() > 0.05
    assert checker.first_contact(free) == (-1, -1)
    # a colliding call leaves no stale results behind
    assert checker.first_contact(np.zeros(2)) == (0, 1)
    assert checker.first_contact(free) == (-1, -1)


def test_scene_without_obstacles_never_collides(arm):
    checker = CollisionChecker(arm, ())
    qs = random_q(arm, np.random.default_rng(5), 500)
    assert checker.pairs == []
    assert checker.any_collision(qs).shape == (500,)
    assert not checker.any_collision(qs).any()
    assert checker.first_contact(qs[0]) == (-1, -1)
    assert checker.distances(qs[0]).shape == (0,)


def test_batch_matches_single_checks(arm):
    rng = np.random.default_rng(9)
    obstacles = random_obstacles(rng, 3, 3)
    qs = random_q(arm, rng, 256)
    batched = CollisionChecker(arm, obstacles, threads=4).any_collision(qs)
    single = CollisionChecker(arm, obstacles)
    np.testing.assert_array_equal(batched, [single.any_collision(q[None])[0] for q in qs])
    np.testing.assert_array_equal(batched, [single.first_contact(q)[0] >= 0 for q in qs])


def test_obstacle_contains_matches_exact_distance():
    """``Obstacle.contains`` (used by scene validation and start sampling) is exact too."""
    rng = np.random.default_rng(3)
    for o in random_obstacles(rng, 3, 3):
        pts = np.asarray(o.center) + rng.uniform(-0.3, 0.3, size=(500, 2))
        tiny = 1e-9
        if o.kind == "circle":
            sd = np.linalg.norm(pts - np.asarray(o.center), axis=1) - o.radius
        else:
            box = rectangle(o.center, np.asarray(o.size) / 2, o.angle)
            sd = np.array([point_rect_signed(p, box) for p in pts])
        for margin in (0.0, 0.05):
            ok = np.abs(sd - margin) > tiny
            np.testing.assert_array_equal(o.contains(pts, margin)[ok], (sd <= margin)[ok])
