"""Tests of :mod:`armrl.sim.planar`, the compiled planar backend, against Pinocchio and coal.

What is cross-checked
---------------------
* The planar ABA against ``pin.aba`` on random states, torques and in-plane plus
  vertical gravity: every packaged arm (``armrl/data/urdf``: two and three links) and
  generated 1..5-link arms with random lengths, masses, centres of mass off the link
  axis and off the plane, joint origins turned about the joint axis and offset along
  it, axes ``-z``, products of inertia, tilted inertial frames, massless flanges, a tip
  with mass, arms flipped by pi about x, y-up files and a world mount: relative error
  below 1e-10.  A model with non-zero placement angles
  (the same arm, body frames turned) gives the same accelerations.
* Planar kinematics (frames, end effector, cylinder segments) against
  ``pin.forwardKinematics`` and :class:`armrl.Arm` to 1e-12.
* Planar distances against coal's ``CollisionChecker.distances`` (to its GJK accuracy,
  ~1e-6), against the exact planar reference of ``tests/chains.py`` (1e-12),
  ``any_collision`` and ``first_contact`` against coal away from contact, and hand-built
  contacts at 1e-9 that coal cannot resolve.
* Whole control steps: ``BatchSim(backend="numba")`` against ``backend="pinocchio"`` from
  the same random states with random actions, in both control modes, on the default scene
  (and on a generated 3-link arm with gravity): identical events, ``hit_joint``,
  ``hit_obstacle``, rewards and steps, states to 1e-9; every event code occurs.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import armrl
from armrl.cli import main
from armrl.config import read_toml
from armrl.errors import PlanarModelError
from armrl.model.collision import CollisionChecker, Obstacle
from armrl.model.scene import DEFAULT_SCENE, data_path, scene_from_table
from armrl.sim import (
    BLOWUP,
    COLLISION,
    GOAL,
    JOINT_LIMIT,
    NONE,
    TIMEOUT,
    BatchSim,
    sample_starts,
)
from armrl.sim.planar import PlanarChecker, PlanarModel, PlanarStepper

from chains import HALF_PI, chain_urdf, exact_distances, random_obstacles

URDF = data_path("urdf", "two_link.urdf")
ABA_RTOL = 1e-10
KIN_ATOL = 1e-12
# coal's GJK/EPA agrees with the exact planar distance to ~1e-6 (tests/test_collision.py);
# measured here: up to 2.2e-6 at any distance on the generated arms, 2e-6 within 1 mm of
# contact; on the packaged arm within 1 cm of contact below 1.5e-6
DIST_TOL = 2.5e-6
NEAR_TOL = 1.5e-6
SIGN_BAND = 1e-6  # any_collision may differ from coal's only this close to contact
STATE_TOL = 1e-9


# -- generated arms -------------------------------------------------------------------------------
def random_arm(folder: Path, n: int, seed: int) -> armrl.Arm:
    """Arm ``seed`` of ``n`` links: seeds cycle through the conventions and oddities.

    Every link has a centre of mass off the link axis and off the plane, a joint origin
    turned about the joint axis and offset along it, an axis of either sign, products of
    inertia and a tilted inertial frame.  Seed ``% 4``: 0 plain, 1 flipped by pi about x,
    2 hung from a world mount, 3 a y-up file; odd seeds add flanges, seeds not divisible
    by 3 a tip mass, even seeds gravity with in-plane components.
    """
    rng = np.random.default_rng(100 * n + seed)
    lengths = rng.uniform(0.15, 0.6, n).tolist()
    masses = rng.uniform(0.1, 2.0, n).tolist()
    tip_mass = float(rng.uniform(0.0, 0.3)) if seed % 3 else 0.0
    up = "y" if seed % 4 == 3 else "z"
    mount = None
    if seed % 4 in (2, 3):  # a y-up file always hangs from a mount, turned about z only for z-up
        turn = float(rng.uniform(-1, 1)) if up == "z" else 0.0
        mount = (float(rng.uniform(-0.2, 0.2)), float(rng.uniform(-0.2, 0.2)), 0.1, turn)
    yaw, axes, com, products, tilt, z = [], [], [], [], [], []
    for length in lengths:  # the draws of one link after the other
        yaw.append(float(rng.uniform(-0.8, 0.8)))
        sign = str(rng.choice(["", "-"]))
        axes.append(f"0 {sign}1 0" if up == "y" else f"0 0 {sign}1")
        com.append((0.45 * length, *rng.uniform(-0.03, 0.03, 2).tolist()))
        products.append(tuple((rng.uniform(-1, 1, 3) * 1e-4).tolist()))
        tilt.append(tuple(rng.uniform(-0.5, 0.5, 3).tolist()))
        z.append(float(rng.uniform(-0.05, 0.05)))
    text = chain_urdf(
        lengths,
        masses,
        com=com,
        yaw=yaw,
        z=z,
        axes=axes,
        products=products,
        inertial_rpy=tilt,
        flange=bool(seed % 2),
        tip_mass=tip_mass,
        up=up,
        flip=seed % 4 == 1,
        mount=mount,
    )
    path = folder / f"chain{n}-{seed}.urdf"
    path.write_text(text)
    gravity = (*rng.uniform(-9.81, 9.81, 2), -9.81) if seed % 2 == 0 else (0.0, 0.0, 0.0)
    return armrl.load_arm(path, gravity=gravity)


# every URDF armrl ships (armrl/data/urdf, the same files as the repository's urdf/)
PACKAGED = sorted(path.stem for path in URDF.parent.glob("*.urdf"))
ARMS = PACKAGED + [f"chain{n}-{seed}" for n in (1, 2, 3, 4, 5) for seed in range(4)]


@pytest.fixture(scope="module", params=ARMS)
def arm(request, tmp_path_factory) -> armrl.Arm:
    if request.param in PACKAGED:
        return armrl.load_arm(data_path("urdf", f"{request.param}.urdf"))
    n, seed = (int(x) for x in request.param.removeprefix("chain").split("-"))
    return random_arm(tmp_path_factory.mktemp(request.param), n, seed)


def test_every_packaged_urdf_is_checked() -> None:
    """The ABA, kinematics and distance checks here run on every URDF in the package and
    in the repository's ``urdf/`` folder (when the tests run from a checkout)."""
    assert {"two_link", "three_link"} <= set(PACKAGED)
    checkout = Path(__file__).resolve().parents[1] / "urdf"
    if checkout.is_dir():
        for path in checkout.glob("*.urdf"):
            assert path.stem in PACKAGED, path
            assert path.read_bytes() == data_path("urdf", path.name).read_bytes(), path


def random_states(arm: armrl.Arm, rng: np.random.Generator, count: int):
    n = arm.n_joints
    q = rng.uniform(arm.lower, arm.upper, (count, n))
    return q, rng.uniform(-5.0, 5.0, (count, n)), rng.uniform(-3.0, 3.0, (count, n))


# -- the planar model -----------------------------------------------------------------------------
def test_two_link_model() -> None:
    model = PlanarModel.from_arm(armrl.load_arm(URDF))
    np.testing.assert_array_equal(model.offset, [[0.0, 0.0], [0.5, 0.0]])
    np.testing.assert_array_equal(model.sign, [1.0, 1.0])
    np.testing.assert_array_equal(model.mass, [0.5, 0.5])
    np.testing.assert_allclose(model.com, [[0.25, 0.0], [0.25, 0.0]], atol=1e-15)
    np.testing.assert_allclose(model.inertia, [0.010529166666666666] * 2, rtol=1e-15)
    np.testing.assert_allclose(model.cyl_end, [[0.5, 0.0], [0.5, 0.0]], atol=1e-15)
    np.testing.assert_allclose(model.tip, [0.5, 0.0])
    assert model.tip_joint == 1 and model.cyl_joint.tolist() == [0, 1]


def test_generated_arms_have_the_oddities(tmp_path: Path) -> None:
    """The generator really produces flipped signs, in-plane gravity and turned frames."""
    signs, gravity = set(), 0
    for n, seed in [(3, 0), (3, 1), (3, 2), (3, 3)]:
        model = PlanarModel.from_arm(random_arm(tmp_path, n, seed))
        signs |= set(model.sign.tolist())
        gravity += np.abs(model.gravity).max() > 1.0
    assert signs == {-1.0, 1.0} and gravity == 2


def test_aba_matches_pinocchio(arm: armrl.Arm) -> None:
    model = PlanarModel.from_arm(arm)
    rng = np.random.default_rng(arm.n_joints)
    q, dq, tau = random_states(arm, rng, 200)
    ours = model.aba(q, dq, tau)
    data = arm.model.createData()
    worst = 0.0
    for k in range(len(q)):
        ref = pin.aba(arm.model, data, q[k], dq[k], tau[k])
        worst = max(worst, np.abs(ours[k] - ref).max() / np.abs(ref).max())
        assert model.aba(q[k], dq[k], tau[k]).shape == (arm.n_joints,)
    assert worst < ABA_RTOL, worst


def test_aba_at_rest_is_gravity_only(arm: armrl.Arm) -> None:
    model = PlanarModel.from_arm(arm)
    q = np.zeros((1, arm.n_joints))
    ddq = model.aba(q, q, q)
    if not model.gravity.any():
        assert (ddq == 0.0).all()
    else:
        ref = pin.aba(arm.model, arm.model.createData(), q[0], q[0], q[0])
        np.testing.assert_allclose(ddq[0], ref, rtol=ABA_RTOL, atol=ABA_RTOL * np.abs(ref).max())


def turned(model: PlanarModel, beta: np.ndarray) -> PlanarModel:
    """The same arm with every body's planar frame turned by ``beta[k]`` (placement angles)."""

    def rot(x: np.ndarray, angle: float) -> np.ndarray:
        c, s = math.cos(angle), math.sin(angle)
        return x @ np.array([[c, s], [-s, c]])  # rows rotated by angle

    out = copy.deepcopy(model)
    out.angle = model.angle + beta - np.concatenate([[0.0], beta[:-1]])
    offset = model.offset.copy()
    for k in range(model.n_joints - 1):
        offset[k + 1] = rot(offset[k + 1], -beta[k])
    out.offset = offset
    out.com = np.array([rot(model.com[k], -beta[k]) for k in range(model.n_joints)])
    j = model.cyl_joint
    out.cyl_start = np.array([rot(a, -beta[i]) for a, i in zip(model.cyl_start, j, strict=True)])
    out.cyl_end = np.array([rot(b, -beta[i]) for b, i in zip(model.cyl_end, j, strict=True)])
    out.tip = rot(model.tip, -beta[model.tip_joint])
    return out


def test_placement_angles(arm: armrl.Arm) -> None:
    """Non-zero placement angles (unused by ``from_arm``) are handled by the kernels."""
    model = PlanarModel.from_arm(arm)
    rng = np.random.default_rng(3)
    other = turned(model, rng.uniform(-np.pi, np.pi, arm.n_joints))
    assert np.abs(other.angle).min() > 0
    q, dq, tau = random_states(arm, rng, 50)
    ref = model.aba(q, dq, tau)
    np.testing.assert_allclose(other.aba(q, dq, tau), ref, rtol=0, atol=1e-11 * np.abs(ref).max())
    np.testing.assert_allclose(other.end_effector(q), model.end_effector(q), atol=KIN_ATOL)
    np.testing.assert_allclose(other.segments(q), model.segments(q), atol=KIN_ATOL)


def test_kinematics_match_pinocchio(arm: armrl.Arm) -> None:
    model = PlanarModel.from_arm(arm)
    rng = np.random.default_rng(4)
    q = rng.uniform(arm.lower, arm.upper, (32, arm.n_joints))
    phi, origin = model.frames(q)
    data = arm.model.createData()
    pin.forwardKinematics(arm.model, data, np.zeros(arm.n_joints))
    rest = [data.oMi[k + 1].rotation.copy() for k in range(arm.n_joints)]
    for b in range(len(q)):
        pin.forwardKinematics(arm.model, data, q[b])
        for k in range(arm.n_joints):
            np.testing.assert_allclose(origin[b, k], data.oMi[k + 1].translation[:2], atol=KIN_ATOL)
            c, s = math.cos(phi[b, k]), math.sin(phi[b, k])
            rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            np.testing.assert_allclose(rz @ rest[k], data.oMi[k + 1].rotation, atol=KIN_ATOL)
    np.testing.assert_allclose(model.end_effector(q), arm.end_effector(q), atol=KIN_ATOL)
    np.testing.assert_allclose(model.segments(q), arm.segments(q), atol=KIN_ATOL)


def _with_link_geometry(shape: str, rpy: str = f"0 {HALF_PI} 0") -> str:
    text = URDF.read_text()
    old = (
        '<collision>\n      <origin xyz="0.25 0 0" rpy="0 1.5707963267948966 0"/>\n'
        '      <geometry><cylinder radius="0.03" length="0.5"/></geometry>'
    )
    assert old in text
    new = f'<collision>\n      <origin xyz="0.25 0 0" rpy="{rpy}"/>\n      '
    new += f"<geometry>{shape}</geometry>"
    return text.replace(old, new, 1)


@pytest.mark.parametrize(
    "text, match",
    [
        (_with_link_geometry('<box size="0.5 0.06 0.06"/>', "0 0 0"), "not a cylinder"),
        (
            _with_link_geometry('<cylinder radius="0.03" length="0.5"/>', "0 1.2 0"),
            "does not lie in the plane",
        ),
    ],
)
def test_unsupported_geometry_is_refused(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "arm.urdf"
    path.write_text(text)
    with pytest.raises(PlanarModelError, match=match):
        PlanarModel.from_arm(armrl.load_arm(path))
    scene = _scene_copy(urdf=path)
    with pytest.raises(PlanarModelError, match=f"{match}.*backend='pinocchio' or 'auto'"):
        BatchSim(scene, backend="numba")
    BatchSim(scene, backend="pinocchio").step(np.zeros((1, 2)))
    with pytest.warns(RuntimeWarning, match=f"{match}.*simulated with Pinocchio and coal"):
        sim = BatchSim(scene)  # "auto" falls back to the reference
    assert sim.backend == "pinocchio" and sim.stepper is None
    sim.step(np.zeros((1, 2)))


def test_train_runs_an_arm_with_box_links(tmp_path: Path, capsys) -> None:
    """``armrl train`` on an arm the compiled model cannot take: Pinocchio steps it."""
    path = tmp_path / "box.urdf"
    path.write_text(_with_link_geometry('<box size="0.5 0.06 0.06"/>', "0 0 0"))
    args = ["train", "ahc-tor", "--urdf", str(path), "--cycles", "1", "--trials", "4"]
    with pytest.warns(RuntimeWarning, match="not a cylinder"):
        assert main([*args, "--seeds", "2", "--out", str(tmp_path / "run")]) == 0
    rows = (tmp_path / "run" / "metrics.csv").read_text().splitlines()
    assert len(rows) == 1 + 2  # a header and one row per seed
    assert "steps/s" in capsys.readouterr().out


def test_backend_argument() -> None:
    scene = armrl.load_scene()
    assert BatchSim(scene).backend == "numba"  # "auto" takes numba where it can
    assert BatchSim(scene).stepper is not None
    assert BatchSim(scene, backend="pinocchio").stepper is None
    with pytest.raises(ValueError, match="backend"):
        BatchSim(scene, backend="bullet")


# -- collisions -----------------------------------------------------------------------------------
def _checkers(arm: armrl.Arm, seed: int):
    rng = np.random.default_rng(seed)
    reach = arm.reach()[1]
    obstacles = random_obstacles(rng, 4, 4, reach)
    base = arm.base_xy
    obstacles = tuple(
        Obstacle(o.name, o.kind, tuple(np.add(o.center, base)), o.radius, o.size, o.angle)
        for o in obstacles
    )
    ours = PlanarChecker(PlanarModel.from_arm(arm), obstacles)
    return rng, obstacles, ours, CollisionChecker(arm, obstacles)


def test_distances_match_coal(arm: armrl.Arm) -> None:
    rng, _, ours, coal = _checkers(arm, 1)
    assert ours.pairs == coal.pairs
    q = np.ascontiguousarray(rng.uniform(arm.lower, arm.upper, (300, arm.n_joints)))
    got = ours.distances(q)
    want = np.array([coal.distances(x) for x in q])
    assert (want < 0).sum() > 20 and (want > 0).sum() > 500  # both sides really exercised
    np.testing.assert_allclose(got, want, rtol=0, atol=DIST_TOL)
    np.testing.assert_array_equal(ours.distances(q[7]), got[7])
    exact = np.array([exact_distances(arm, coal.obstacles, x) for x in q])  # exact planar
    np.testing.assert_allclose(got, exact, rtol=0, atol=1e-12)

    closest = got.min(axis=1)
    clear = np.abs(closest) > SIGN_BAND
    hit = ours.any_collision(q)
    np.testing.assert_array_equal(hit, closest <= 0)
    np.testing.assert_array_equal(hit[clear], coal.any_collision(q)[clear])
    every_pair_clear = (np.abs(got) > SIGN_BAND).all(axis=1)
    assert every_pair_clear.mean() > 0.95
    for k in np.flatnonzero(every_pair_clear)[:100]:
        first = ours.first_contact(q[k])
        assert first == coal.first_contact(q[k])
        if first != (-1, -1):
            assert got[k, ours.pairs.index(first)] <= 0


def test_distances_match_exact_planar_reference() -> None:
    """Against the independent exact planar distance of ``tests/chains.py``."""
    arm = armrl.load_arm(URDF)
    for seed in (2, 3):
        rng, obstacles, ours, _ = _checkers(arm, seed)
        q = rng.uniform(arm.lower, arm.upper, (500, 2))
        want = np.array([exact_distances(arm, obstacles, x) for x in q])
        np.testing.assert_allclose(ours.distances(q), want, rtol=0, atol=1e-12)


def test_near_contact_matches_coal() -> None:
    """Configurations bisected onto contact: coal and the planar distance agree to ~1e-6,
    and their contact answers differ only within ``SIGN_BAND``."""
    scene = armrl.load_scene()
    arm = scene.arm
    ours = PlanarChecker(PlanarModel.from_arm(arm), scene.obstacles)
    coal = scene.checker()
    rng = np.random.default_rng(5)
    free = rng.uniform(arm.lower, arm.upper, (4000, 2))
    hit = rng.uniform(arm.lower, arm.upper, (4000, 2))
    keep = ~ours.any_collision(free) & ours.any_collision(hit)
    free, hit = free[keep][:150], hit[keep][:150]
    lo, hi = np.zeros(len(free)), np.ones(len(free))
    for _ in range(40):  # bisection on the planar answer
        mid = (lo + hi) / 2
        touch = ours.any_collision(free + mid[:, None] * (hit - free))
        hi, lo = np.where(touch, mid, hi), np.where(touch, lo, mid)
    offsets = rng.choice([-1e-4, -1e-6, -1e-8, 0.0, 1e-8, 1e-6, 1e-4], len(free))
    q = np.ascontiguousarray(free + (hi + offsets)[:, None] * (hit - free))
    got = ours.distances(q)
    want = np.array([coal.distances(x) for x in q])
    np.testing.assert_allclose(got, want, rtol=0, atol=NEAR_TOL)
    closest = got.min(axis=1)
    assert (np.abs(closest) < 1e-6).sum() > 50
    clear = np.abs(closest) > SIGN_BAND
    np.testing.assert_array_equal(ours.any_collision(q)[clear], coal.any_collision(q)[clear])


@pytest.mark.parametrize("gap", [1e-9, -1e-9])
def test_contact_resolved_below_coal_tolerance(gap: float) -> None:
    arm = armrl.load_arm(URDF)
    model = PlanarModel.from_arm(arm)
    r, big = arm.cylinders[0].radius, 0.1
    cases = [
        Obstacle("side", "circle", (0.25, r + big + gap), radius=big),
        Obstacle("cap", "circle", (1.0 + big + gap, 0.0), radius=big),
        Obstacle(
            "corner", "box", (0.3, r + big / math.sqrt(2) + gap), size=(big, big), angle=math.pi / 4
        ),
        Obstacle("face", "box", (0.2, -(r + big / 2 + gap)), size=(big, big)),
    ]
    for o in cases:
        checker = PlanarChecker(model, (o,))
        q = np.zeros((1, 2))
        d = checker.distances(q[0])
        assert d.min() == pytest.approx(gap, abs=1e-15)
        assert checker.any_collision(q)[0] == (gap < 0)


def test_no_obstacles() -> None:
    checker = PlanarChecker(PlanarModel.from_arm(armrl.load_arm(URDF)), ())
    q = np.zeros((3, 2))
    assert checker.pairs == [] and checker.distances(q).shape == (3, 0)
    assert not checker.any_collision(q).any() and checker.first_contact(q[0]) == (-1, -1)


# -- whole control steps --------------------------------------------------------------------------
def _scene_copy(urdf=URDF, **changes) -> armrl.Scene:
    table = copy.deepcopy(read_toml(DEFAULT_SCENE))
    for key, value in changes.items():
        table[key] = value if key == "obstacles" else {**table.get(key, {}), **value}
    return scene_from_table(table, urdf=urdf)


def _near_threshold(
    scene: armrl.Scene,
    checker: PlanarChecker,
    model: PlanarModel,
    q: np.ndarray,
    dq: np.ndarray,
    event: np.ndarray,
) -> np.ndarray:
    """Lanes whose state lies within 1e-6 of contact or 1e-9 of a joint limit, the goal's
    tolerance or the speed bound: the two backends may legitimately part there (coal's
    contact answer is only good to ~1e-6; accelerations differ in the last bits).  A lane
    that blew up sits at rest, clipped into its limits: that is no threshold."""
    cfg = scene.config
    out = np.zeros(len(q), dtype=bool)
    if checker.pairs:
        out |= np.abs(checker.distances(q)).min(axis=1) < SIGN_BAND
    at_limit = (np.abs(q - model.lower) < 1e-9) | (np.abs(q - model.upper) < 1e-9)
    out |= at_limit.any(axis=1) & (event != BLOWUP)
    goal = np.linalg.norm(model.end_effector(q) - scene.goal, axis=1)
    out |= np.abs(goal - cfg.goal.tolerance) < 1e-9
    return out | (np.abs(np.abs(dq) - cfg.sim.max_speed) < 1e-9).any(axis=1)


def compare_backends(scene: armrl.Scene, mode: str, batch: int, steps: int, seed: int):
    """Step both backends side by side from the same states with the same actions.

    Lanes that end (in either backend) restart at the same new random state in both.
    Returns the events seen, the (joint, obstacle) pairs hit, the number of lanes
    excluded near a threshold and the largest state difference.
    """
    rng = np.random.default_rng(seed)
    fast = BatchSim(scene, batch, mode, backend="numba")
    slow = BatchSim(scene, batch, mode, backend="pinocchio")
    model = fast.stepper.model
    checker = fast.stepper.checker
    arm = scene.arm
    n = arm.n_joints

    def place(lanes: np.ndarray) -> None:
        q = rng.uniform(arm.lower, arm.upper, (len(lanes), n))
        fast_lane = rng.random(len(lanes)) < 0.1  # some lanes start close to the speed bound
        dq = rng.uniform(-3, 3, (len(lanes), n))
        dq[fast_lane] = rng.uniform(-0.95, 0.95, (fast_lane.sum(), n)) * scene.config.sim.max_speed
        for sim in (fast, slow):
            sim.set_state(lanes, q, dq)

    scale = arm.effort if mode == "torque" else np.full(n, scene.config.sim.max_position_change)
    size = np.empty((batch, 1))

    def restart(lanes: np.ndarray) -> None:
        place(lanes)  # and a new action size: tiny, small, medium or full
        size[lanes] = rng.choice([0.001, 0.02, 0.2, 1.0], (len(lanes), 1))

    restart(np.arange(batch))
    events, hits, excluded, worst = np.zeros(6, dtype=np.int64), set(), 0, 0.0
    for _ in range(steps):
        action = rng.uniform(-1.0, 1.0, (batch, n)) * size * scale
        a, b = fast.step(action), slow.step(action)
        skip = _near_threshold(scene, checker, model, fast.q, fast.dq, a.event) | _near_threshold(
            scene, checker, model, slow.q, slow.dq, b.event
        )
        keep = ~skip
        excluded += int(skip.sum())
        for name in ("event", "hit_joint", "hit_obstacle", "terminated", "truncated"):
            np.testing.assert_array_equal(
                getattr(a, name)[keep], getattr(b, name)[keep], err_msg=name
            )
        np.testing.assert_allclose(a.reward[keep], b.reward[keep], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(fast.steps, slow.steps)
        diff = max(
            np.abs(fast.q - slow.q)[keep].max(initial=0.0),
            np.abs(fast.dq - slow.dq)[keep].max(initial=0.0),
        )
        assert diff < STATE_TOL, diff
        worst = max(worst, diff)
        events += np.bincount(a.event[keep], minlength=6)
        hits |= set(
            zip(
                a.hit_joint[keep & (a.event == COLLISION)].tolist(),
                a.hit_obstacle[keep & (a.event == COLLISION)].tolist(),
                strict=True,
            )
        )
        done = a.terminated | a.truncated | b.terminated | b.truncated | skip
        if done.any():
            restart(np.flatnonzero(done))
    return events, hits, excluded, worst


@pytest.mark.parametrize("mode", ["torque", "position"])
def test_control_steps_match_pinocchio(mode: str) -> None:
    scene = armrl.load_scene()
    events, hits, excluded, worst = compare_backends(scene, mode, batch=256, steps=120, seed=7)
    assert (events[[NONE, GOAL, COLLISION, JOINT_LIMIT, TIMEOUT, BLOWUP]] > 0).all(), events
    assert hits == {(1, 0), (1, 1), (1, 2)}, hits  # link 1 cannot reach any obstacle
    assert excluded <= 2, excluded  # measured: 0
    assert worst < STATE_TOL


def test_control_steps_match_pinocchio_on_a_generated_arm(tmp_path: Path) -> None:
    """Flipped axes, turned joint origins, a flange and in-plane gravity, stepped."""
    arm = random_arm(tmp_path, 3, 0)
    reach = arm.reach()[1]
    base = arm.base_xy
    rng = np.random.default_rng(11)
    obstacles = [
        {
            "name": o.name,
            "kind": o.kind,
            "center": list(np.add(o.center, base)),
            **(
                {"radius": o.radius}
                if o.kind == "circle"
                else {"size": list(o.size), "angle": o.angle}
            ),
        }
        for o in random_obstacles(rng, 2, 2, reach)
    ]
    goal = base + 0.6 * reach * np.array([math.cos(0.4), math.sin(0.4)])
    obstacles = [
        o
        for o in obstacles
        if np.linalg.norm(np.subtract(o["center"], goal)) > 0.4
        and np.linalg.norm(np.subtract(o["center"], base)) > 0.3
    ]
    assert obstacles
    scene = _scene_copy(
        urdf=arm.path,
        obstacles=obstacles,
        goal={"position": goal.tolist(), "tolerance": 0.1},
        sim={"gravity": [3.0, -4.0, -9.81], "max_steps": 30},
    )
    assert PlanarModel.from_arm(scene.arm).gravity.tolist() == [3.0, -4.0]
    for mode in ("torque", "position"):
        events, _, excluded, _ = compare_backends(scene, mode, batch=64, steps=40, seed=3)
        assert events[COLLISION] > 0 and events[JOINT_LIMIT] > 0 and events[NONE] > 0
        assert excluded <= 2


def test_frozen_lane_and_goal_semantics() -> None:
    """A lane placed in contact ends at the first substep in both backends, frozen there."""
    scene = armrl.load_scene()
    pillar = np.array(scene.obstacles[0].center)
    angle = math.atan2(pillar[1], pillar[0])
    q = np.array([[angle, 0.0], [0.0, 0.0]])  # link 2 through the pillar; a free lane
    dq = np.array([[2.0, -1.0], [0.0, 0.0]])
    out = []
    for backend in ("numba", "pinocchio"):
        sim = BatchSim(scene, 2, "torque", backend=backend)
        sim.set_state(np.arange(2), q, dq)
        res = sim.step(np.zeros((2, 2)))
        out.append((res, sim.q.copy(), sim.dq.copy()))
    (a, qa, dqa), (b, qb, dqb) = out
    assert a.event.tolist() == b.event.tolist() == [COLLISION, NONE]
    assert a.hit_joint[0] == b.hit_joint[0] == 1 and a.hit_obstacle[0] == b.hit_obstacle[0] == 0
    dt = scene.config.sim.dt
    np.testing.assert_array_equal(qa[0], q[0] + dt * dqa[0])  # frozen after one substep
    np.testing.assert_allclose(qa, qb, atol=1e-14)
    np.testing.assert_allclose(dqa, dqb, atol=1e-14)
    assert a.reward[0] == pytest.approx(-0.025 * abs(dqa[0, 1]), rel=1e-12)
    np.testing.assert_allclose(a.reward, b.reward, rtol=0, atol=1e-14)


def test_stepper_leaves_sample_starts_and_in_collision_alone() -> None:
    scene = armrl.load_scene()
    sim = BatchSim(scene, 4)
    starts = sample_starts(sim, np.random.default_rng(0), 16)
    assert not sim.in_collision(starts).any()
    assert not PlanarStepper(scene, "torque").checker.any_collision(starts).any()
