"""Tests of :mod:`armrl.model.arm`: loading planar arms and their kinematics and dynamics.

What is cross-checked
---------------------
* ``urdf/two_link.urdf`` loads with the joints, limits and efforts written in the file,
  and its end effector is where the geometry of two 0.5 m links puts it.
* :meth:`Arm.end_effector` (numpy, ``(n,)`` and ``(B, n)``) against
  ``pin.framesForwardKinematics`` on the tip frame, to 1e-12, for random angles.
* :meth:`Arm.segments` against ``pin.updateGeometryPlacements`` (the collision
  cylinders' axes), and their shapes.
* :meth:`Arm.forward_dynamics` for ``(n,)`` (``pin.aba``) against ``(B, n)``
  (``pin.abaInParallel``, one and two threads) against a direct ``pin.aba`` call;
  :meth:`Arm.kinetic_energy` against ``0.5 dq^T M(q) dq`` from ``pin.crba``; gravity
  against the closed-form pendulum.
* :meth:`Arm.reach` against closed-form annuli and against sampled end effectors.
* URDF conventions of other tools load and keep kinematics exact: a joint origin
  turned about z, a centre of mass off the link axis, fixed links without
  ``<inertial>`` (tip and flange), a flipped axis ``0 0 -1``, a non-unit axis, a
  ``world`` link with an offset base, a y-up frame convention, point-mass links, extra
  ``<transmission>``/``<gazebo>`` tags, and 1-, 3- and 4-link arms generated here.
* Validation does not depend on the order of the file (a tip welded after the joint
  that moves it carries that link's mass) and walks 2000 welded links without recursion.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from armrl import Arm, URDFError, load_arm

from chains import HALF_PI, chain_urdf

URDF_DIR = Path(__file__).resolve().parents[1] / "urdf"
TWO_LINK = URDF_DIR / "two_link.urdf"


def write(tmp_path: Path, text: str, name: str = "arm.urdf") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def pin_tip(arm: Arm, q: np.ndarray, frame: str = "tip") -> np.ndarray:
    """Tip frame position in the plane by Pinocchio's own frame kinematics."""
    data = arm.model.createData()
    pin.framesForwardKinematics(arm.model, data, np.asarray(q, dtype=float))
    return data.oMf[arm.model.getFrameId(frame)].translation[:2].copy()


def random_q(arm: Arm, rng: np.random.Generator, size: int) -> np.ndarray:
    return rng.uniform(arm.lower, arm.upper, size=(size, arm.n_joints))


@pytest.fixture(scope="module")
def two_link() -> Arm:
    return load_arm(TWO_LINK)


TWO_TEXT = TWO_LINK.read_text()
JOINT2_ORIGIN = '<origin xyz="0.5 0 0" rpy="0 0 0"/>\n    <axis xyz="0 0 1"/>'
JOINT1_ORIGIN = '<origin xyz="0.0 0 0" rpy="0 0 0"/>\n    <axis xyz="0 0 1"/>'
LINK1_COM = '<origin xyz="0.25 0 0" rpy="0 0 0"/>\n      <mass value="0.5"/>'
WORLD = (
    '<link name="world"/><joint name="mount" type="fixed"><parent link="world"/>'
    '<child link="base"/><origin xyz="0.1 -0.2 0.3" rpy="0 0 0.5"/></joint>'
)


def _replace(text: str, old: str, new: str, count: int = 1) -> str:
    assert old in text, old
    return text.replace(old, new, count)


def _flange(text: str) -> str:
    """A massless fixed link between link1 and joint2, as CAD exporters write."""
    text = _replace(
        text,
        '<joint name="joint2" type="revolute">\n    <parent link="link1"/>',
        '<joint name="flange_joint" type="fixed"><parent link="link1"/><child link="flange"/>'
        '<origin xyz="0.3 0 0" rpy="0 0 0.2"/></joint><link name="flange"/>\n'
        '  <joint name="joint2" type="revolute">\n    <parent link="flange"/>',
    )
    # joint2 now sits 0.3 m along link1 and turned by 0.2 rad; put it back where it was
    c, s = math.cos(-0.2), math.sin(-0.2)
    return _replace(
        text,
        JOINT2_ORIGIN,
        f'<origin xyz="{0.2 * c!r} {0.2 * s!r} 0" rpy="0 0 -0.2"/>\n    <axis xyz="0 0 1"/>',
    )


def _y_up(text: str) -> str:
    """Every frame turned by 90 degrees about x, joints about their local y."""
    text = _replace(
        text,
        '<link name="base">',
        '<link name="world"/><joint name="mount" type="fixed"><parent link="world"/>'
        f'<child link="base"/><origin xyz="0 0 0" rpy="{HALF_PI} 0 0"/></joint>'
        '<link name="base">',
    )
    return text.replace('<axis xyz="0 0 1"/>', '<axis xyz="0 1 0"/>')


VARIANTS = {
    "two_link": TWO_TEXT,
    "origin_yaw": _replace(TWO_TEXT, JOINT2_ORIGIN, JOINT2_ORIGIN.replace("0 0 0", "0 0 0.3")),
    "com_off_axis": _replace(TWO_TEXT, LINK1_COM, LINK1_COM.replace("0.25 0 0", "0.3 0.04 0.01")),
    "flipped_axis": _replace(TWO_TEXT, JOINT1_ORIGIN, JOINT1_ORIGIN.replace("0 0 1", "0 0 -1")),
    "non_unit_axis": _replace(TWO_TEXT, JOINT2_ORIGIN, JOINT2_ORIGIN.replace("0 0 1", "0 0 2.5")),
    "flipped_plane": _replace(
        TWO_TEXT, JOINT1_ORIGIN, JOINT1_ORIGIN.replace('rpy="0 0 0"', 'rpy="3.141592653589793 0 0"')
    ),
    "world_mount": _replace(TWO_TEXT, '<link name="base">', WORLD + '<link name="base">'),
    "flange": _flange(TWO_TEXT),
    "y_up": _y_up(TWO_TEXT),
    "tip_with_visual": _replace(
        TWO_TEXT,
        '<link name="tip"/>',
        '<link name="tip"><visual><geometry><sphere radius="0.01"/></geometry></visual></link>',
    ),
    "extra_tags": _replace(
        TWO_TEXT,
        "</robot>",
        '<material name="red"><color rgba="1 0 0 1"/></material>'
        '<transmission name="t1"><type>transmission_interface/SimpleTransmission</type>'
        '<joint name="joint1"/></transmission><gazebo reference="link1"><mu1>0.2</mu1></gazebo>'
        "</robot>",
    ),
    "three_link": chain_urdf([0.4, 0.35, 0.25], [0.6, 0.4, 0.2]),
    "four_link": chain_urdf(
        [0.3, 0.3, 0.2, 0.2],
        [0.5, 0.4, 0.3, 0.2],
        com=[(0.15, 0.01, 0.0), (0.1, -0.02, 0.0), (0.1, 0.0, 0.02), (0.12, 0.0, 0.0)],
        yaw=[0.1, -0.4, 0.2, 0.0],
        axes=["0 0 1", "0 0 -1", "0 0 1", "0 0 -1"],
    ),
    "point_masses": chain_urdf(
        [0.5, 0.5], [0.5, 0.5], com=[(0.5, 0.0, 0.0), (0.5, 0.0, 0.0)], point_mass=True
    ),
}


@pytest.fixture(scope="module", params=sorted(VARIANTS))
def variant(request, tmp_path_factory) -> Arm:
    folder = tmp_path_factory.mktemp(request.param)
    return load_arm(write(folder, VARIANTS[request.param]))


# -- the packaged two-link arm ------------------------------------------------------------------
def test_two_link_loads_as_written(two_link: Arm) -> None:
    assert two_link.n_joints == 2
    assert two_link.joint_names == ["joint1", "joint2"]
    np.testing.assert_array_equal(two_link.lower, [-2.8, -2.6])
    np.testing.assert_array_equal(two_link.upper, [2.8, 2.6])
    np.testing.assert_array_equal(two_link.effort, [100.0, 100.0])
    np.testing.assert_array_equal(two_link.velocity_limit, [50.0, 50.0])
    np.testing.assert_array_equal(two_link.base_xy, [0.0, 0.0])
    assert two_link.plane_z == 0.0
    assert [c.joint for c in two_link.cylinders] == [0, 1]
    assert all(c.radius == pytest.approx(0.03) for c in two_link.cylinders)
    assert sum(i.mass for i in two_link.model.inertias) == pytest.approx(1.0)
    assert "two_link.urdf" in repr(two_link)


def test_packaged_copy_is_the_same_arm() -> None:
    from armrl.model.scene import data_path

    assert data_path("urdf", "two_link.urdf").read_text() == TWO_TEXT


@pytest.mark.parametrize(
    "q, tip",
    [
        ((0.0, 0.0), (1.0, 0.0)),
        ((math.pi / 2, 0.0), (0.0, 1.0)),
        ((0.0, math.pi / 2), (0.5, 0.5)),
        ((math.pi / 2, -math.pi / 2), (0.5, 0.5)),
        ((-math.pi / 4, 3 * math.pi / 4), (math.sqrt(0.125), 0.5 - math.sqrt(0.125))),
    ],
)
def test_two_link_end_effector_closed_form(two_link: Arm, q, tip) -> None:
    np.testing.assert_allclose(two_link.end_effector(np.array(q)), tip, atol=1e-15)


def test_two_link_tip_frame_argument() -> None:
    elbow = load_arm(TWO_LINK, tip_frame="link2")
    q = np.array([0.7, -1.1])
    np.testing.assert_allclose(elbow.end_effector(q), [0.5 * math.cos(0.7), 0.5 * math.sin(0.7)])
    np.testing.assert_allclose(elbow.end_effector(q), pin_tip(elbow, q, "link2"), atol=1e-12)
    assert elbow.reach() == pytest.approx((0.5, 0.5))


# -- kinematics against Pinocchio ---------------------------------------------------------------
def test_end_effector_matches_pinocchio(variant: Arm) -> None:
    rng = np.random.default_rng(0)
    q = random_q(variant, rng, 64)
    batch = variant.end_effector(q)
    assert batch.shape == (64, 2)
    for k in range(len(q)):
        one = variant.end_effector(q[k])
        assert one.shape == (2,)
        reference = pin_tip(variant, q[k])
        np.testing.assert_allclose(one, reference, rtol=0, atol=1e-12)
        np.testing.assert_allclose(batch[k], reference, rtol=0, atol=1e-12)


def test_end_effector_accepts_lists_and_leaves_input(two_link: Arm) -> None:
    q = np.array([[0.1, 0.2], [0.3, -0.4]])
    before = q.copy()
    np.testing.assert_array_equal(two_link.end_effector(q.tolist()), two_link.end_effector(q))
    np.testing.assert_array_equal(q, before)


def test_joint_frames_match_pinocchio(variant: Arm) -> None:
    rng = np.random.default_rng(1)
    data = variant.model.createData()
    for q in random_q(variant, rng, 8):
        rot, pos = variant.joint_frames(q)
        pin.forwardKinematics(variant.model, data, q)
        for k in range(variant.n_joints):
            np.testing.assert_allclose(rot[k], data.oMi[k + 1].rotation, atol=1e-12)
            np.testing.assert_allclose(pos[k], data.oMi[k + 1].translation, atol=1e-12)


def test_segments_match_collision_geometry(variant: Arm) -> None:
    rng = np.random.default_rng(2)
    q = random_q(variant, rng, 16)
    m = len(variant.cylinders)
    assert m >= variant.n_joints
    seg = variant.segments(q)
    assert seg.shape == (16, m, 2, 2)
    assert variant.segments(q[0]).shape == (m, 2, 2)
    np.testing.assert_array_equal(variant.segments(q[3]), seg[3])
    model, geom = variant.model, variant.collision_model
    data, gdata = model.createData(), pin.GeometryData(geom)
    index = {g.name: i for i, g in enumerate(geom.geometryObjects)}
    for k in range(len(q)):
        pin.updateGeometryPlacements(model, data, geom, gdata, q[k])
        for c, cyl in enumerate(variant.cylinders):
            place = gdata.oMg[index[cyl.name]]
            half = geom.geometryObjects[index[cyl.name]].geometry.halfLength
            a = place.translation - half * place.rotation[:, 2]
            b = place.translation + half * place.rotation[:, 2]
            np.testing.assert_allclose(seg[k, c, 0], a[:2], atol=1e-12)
            np.testing.assert_allclose(seg[k, c, 1], b[:2], atol=1e-12)


def test_two_link_segments_join_up(two_link: Arm) -> None:
    q = np.array([0.4, -1.3])
    seg = two_link.segments(q)
    np.testing.assert_allclose(seg[0, 0], [0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(seg[0, 1], seg[1, 0], atol=1e-15)
    np.testing.assert_allclose(seg[1, 1], two_link.end_effector(q), atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1), [0.5, 0.5])


# -- reach --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "lengths, expected",
    [
        ([0.5, 0.5], (0.0, 1.0)),
        ([0.7, 0.3], (0.4, 1.0)),
        ([0.3, 0.7], (0.4, 1.0)),
        ([0.5, 0.2, 0.1], (0.2, 0.8)),
        ([0.3, 0.3, 0.3, 0.2], (0.0, 1.1)),
    ],
)
def test_reach_closed_form(tmp_path: Path, lengths, expected) -> None:
    arm = load_arm(write(tmp_path, chain_urdf(lengths, [0.5] * len(lengths))))
    assert arm.reach() == pytest.approx(expected, abs=1e-12)


def test_reach_bounds_sampled_end_effectors(variant: Arm) -> None:
    inner, outer = variant.reach()
    assert 0.0 <= inner < outer
    rng = np.random.default_rng(3)
    q = rng.uniform(-math.pi, math.pi, size=(4000, variant.n_joints))
    r = np.linalg.norm(variant.end_effector(q) - variant.base_xy, axis=1)
    assert r.min() >= inner - 1e-12
    assert r.max() <= outer + 1e-12
    # a planar chain can stretch out to its full outer radius
    assert r.max() > 0.9 * outer


def test_reach_of_two_link(two_link: Arm) -> None:
    assert two_link.reach() == pytest.approx((0.0, 1.0))
    assert np.linalg.norm(two_link.end_effector(np.zeros(2))) == pytest.approx(1.0)


# -- dynamics -----------------------------------------------------------------------------------
def test_forward_dynamics_single_batch_and_pinocchio_agree(variant: Arm) -> None:
    rng = np.random.default_rng(4)
    n, size = variant.n_joints, 32
    q = random_q(variant, rng, size)
    dq = rng.uniform(-3, 3, (size, n))
    tau = rng.uniform(-2, 2, (size, n))
    inputs = [x.copy() for x in (q, dq, tau)]
    batch = variant.forward_dynamics(q, dq, tau)
    threaded = variant.forward_dynamics(q, dq, tau, threads=2)
    assert batch.shape == (size, n)
    for x, y in zip(inputs, (q, dq, tau), strict=True):
        np.testing.assert_array_equal(x, y)
    data = variant.model.createData()
    for k in range(size):
        reference = pin.aba(variant.model, data, q[k], dq[k], tau[k]).copy()
        scale = np.abs(reference).max()
        one = variant.forward_dynamics(q[k], dq[k], tau[k])
        assert one.shape == (n,)
        np.testing.assert_allclose(one, reference, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(batch[k], reference, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(threaded[k], reference, rtol=0, atol=1e-12 * scale)
        # and ABA inverts Pinocchio's inverse dynamics
        np.testing.assert_allclose(
            pin.rnea(variant.model, data, q[k], dq[k], one), tau[k], atol=1e-10 * (1 + scale)
        )


def test_forward_dynamics_batch_of_one_and_non_contiguous(two_link: Arm) -> None:
    rng = np.random.default_rng(5)
    big = rng.uniform(-1, 1, (3, 6, 2))
    q, dq, tau = big[0, ::2], big[1, ::2], big[2, ::2]  # strided views
    assert not q.flags.c_contiguous
    out = two_link.forward_dynamics(q, dq, tau)
    for k in range(3):
        np.testing.assert_allclose(
            out[k], two_link.forward_dynamics(q[k], dq[k], tau[k]), rtol=1e-12, atol=1e-12
        )
    np.testing.assert_allclose(
        two_link.forward_dynamics(q[:1], dq[:1], tau[:1])[0], out[0], rtol=1e-12, atol=1e-12
    )


def test_kinetic_energy_is_half_dq_m_dq(variant: Arm) -> None:
    rng = np.random.default_rng(6)
    for q in random_q(variant, rng, 8):
        dq = rng.uniform(-3, 3, variant.n_joints)
        m = pin.crba(variant.model, variant.model.createData(), q)
        m = np.triu(m) + np.triu(m, 1).T
        assert variant.kinetic_energy(q, dq) == pytest.approx(0.5 * dq @ m @ dq, rel=1e-12)
    assert variant.kinetic_energy(q, np.zeros(variant.n_joints)) == 0.0


def test_two_link_mass_matrix_closed_form(two_link: Arm) -> None:
    """Uniform rods of mass m, length l: M11 = 2 I + m l^2 (1.5 + cos q2), M22 = I + m l^2 / 4."""
    m, length = 0.5, 0.5
    izz = 0.010529166666666666  # about the centre of mass, from the file
    for q2 in (0.0, 0.7, -2.0):
        q = np.array([0.3, q2])
        dq = np.array([1.0, 0.0])
        m11 = 2 * izz + m * length**2 * (1.5 + math.cos(q2))
        assert two_link.kinetic_energy(q, dq) == pytest.approx(0.5 * m11, rel=1e-12)
        dq = np.array([0.0, 1.0])
        assert two_link.kinetic_energy(q, dq) == pytest.approx(0.5 * (izz + m * 0.0625), rel=1e-12)


def test_gravity_is_a_pendulum(tmp_path: Path) -> None:
    length, m, radius = 0.6, 1.3, 0.03
    path = write(tmp_path, chain_urdf([length], [m], radius=radius))
    izz = m * (3 * radius**2 + length**2) / 12
    arm = load_arm(path, gravity=(0.0, -9.81, 0.0))
    for q in (0.0, 0.5, -1.2):
        ddq = arm.forward_dynamics(np.array([q]), np.zeros(1), np.zeros(1))
        expected = -m * 9.81 * (length / 2) * math.cos(q) / (izz + m * (length / 2) ** 2)
        assert ddq[0] == pytest.approx(expected, rel=1e-12)
    # gravity along the joint axes does no work on a planar arm
    down = load_arm(path, gravity=(0.0, 0.0, -9.81))
    assert down.forward_dynamics(np.array([0.5]), np.zeros(1), np.zeros(1))[0] == pytest.approx(
        0.0, abs=1e-12
    )
    assert load_arm(path).forward_dynamics(np.zeros(1), np.zeros(1), np.zeros(1))[0] == 0.0


# -- URDF conventions of other tools ------------------------------------------------------------
def test_origin_yaw_turns_the_second_link(tmp_path: Path) -> None:
    arm = load_arm(write(tmp_path, VARIANTS["origin_yaw"]))
    tip = arm.end_effector(np.zeros(2))
    np.testing.assert_allclose(tip, [0.5 + 0.5 * math.cos(0.3), 0.5 * math.sin(0.3)], atol=1e-15)
    assert arm.reach() == pytest.approx((0.0, 1.0))


def test_flipped_axis_turns_the_other_way(tmp_path: Path, two_link: Arm) -> None:
    flipped = load_arm(write(tmp_path, VARIANTS["flipped_axis"]))
    q = np.array([0.4, -0.9])
    np.testing.assert_allclose(
        flipped.end_effector(q), two_link.end_effector(q * [-1, 1]), atol=1e-15
    )
    # the same arm otherwise: mirrored angle, same dynamics
    dq, tau = np.array([0.3, 1.1]), np.array([0.2, -0.1])
    np.testing.assert_allclose(
        flipped.forward_dynamics(q, dq, tau) * [-1, 1],
        two_link.forward_dynamics(q * [-1, 1], dq * [-1, 1], tau * [-1, 1]),
        rtol=1e-12,
        atol=1e-12,
    )


def test_world_mount_moves_the_base(tmp_path: Path) -> None:
    arm = load_arm(write(tmp_path, VARIANTS["world_mount"]))
    np.testing.assert_allclose(arm.base_xy, [0.1, -0.2])
    assert arm.plane_z == pytest.approx(0.3)
    np.testing.assert_allclose(
        arm.end_effector(np.zeros(2)), [0.1 + math.cos(0.5), -0.2 + math.sin(0.5)], atol=1e-15
    )
    assert arm.reach() == pytest.approx((0.0, 1.0))


def test_equivalent_files_give_the_same_arm(tmp_path: Path, two_link: Arm) -> None:
    """A flange, a y-up convention and a non-unit axis change the file, not the arm."""
    rng = np.random.default_rng(7)
    q = random_q(two_link, rng, 16)
    dq, tau = rng.uniform(-2, 2, q.shape), rng.uniform(-1, 1, q.shape)
    for name in ("flange", "y_up", "non_unit_axis", "tip_with_visual", "extra_tags"):
        arm = load_arm(write(tmp_path, VARIANTS[name], f"{name}.urdf"))
        assert arm.n_joints == 2
        np.testing.assert_allclose(arm.end_effector(q), two_link.end_effector(q), atol=1e-12)
        np.testing.assert_allclose(
            arm.forward_dynamics(q, dq, tau),
            two_link.forward_dynamics(q, dq, tau),
            rtol=1e-10,
            atol=1e-10,
        )
        assert arm.reach() == pytest.approx(two_link.reach())


def test_link_without_inertial_adds_no_mass(tmp_path: Path) -> None:
    arm = load_arm(write(tmp_path, VARIANTS["flange"]))
    assert sum(i.mass for i in arm.model.inertias) == pytest.approx(1.0)
    assert arm.joint_names == ["joint1", "joint2"]


def test_com_off_axis_changes_dynamics(tmp_path: Path, two_link: Arm) -> None:
    arm = load_arm(write(tmp_path, VARIANTS["com_off_axis"]))
    np.testing.assert_allclose(arm.model.inertias[1].lever, [0.3, 0.04, 0.01])
    q, dq, tau = np.array([0.2, 0.5]), np.array([1.0, -1.0]), np.array([0.3, 0.1])
    assert not np.allclose(arm.forward_dynamics(q, dq, tau), two_link.forward_dynamics(q, dq, tau))
    np.testing.assert_allclose(arm.end_effector(q), two_link.end_effector(q), atol=1e-15)


def test_point_mass_arm_closed_form(tmp_path: Path) -> None:
    """Textbook arm: masses m at the link ends, no rotational inertia of their own."""
    arm = load_arm(write(tmp_path, VARIANTS["point_masses"]))
    m, length = 0.5, 0.5
    for q2 in (0.0, 1.0, -2.5):
        q = np.array([0.0, q2])
        m11 = m * length**2 + m * length**2 * (2 + 2 * math.cos(q2))
        assert arm.kinetic_energy(q, np.array([1.0, 0.0])) == pytest.approx(0.5 * m11)
        assert arm.kinetic_energy(q, np.array([0.0, 1.0])) == pytest.approx(0.5 * m * length**2)


@pytest.mark.parametrize("n", [3, 4])
def test_generated_chain_loads(tmp_path: Path, n: int) -> None:
    rng = np.random.default_rng(n)
    lengths = rng.uniform(0.2, 0.5, n).tolist()
    arm = load_arm(write(tmp_path, chain_urdf(lengths, rng.uniform(0.1, 1.0, n).tolist())))
    assert arm.n_joints == n
    assert arm.joint_names == [f"joint{k + 1}" for k in range(n)]
    assert arm.reach()[1] == pytest.approx(sum(lengths))
    assert len(arm.cylinders) == n
    q = random_q(arm, rng, 8)
    np.testing.assert_allclose(
        arm.end_effector(q), np.array([pin_tip(arm, x) for x in q]), atol=1e-12
    )


def test_end_effector_without_tip_link_is_the_cylinder_end(tmp_path: Path) -> None:
    arm = load_arm(write(tmp_path, chain_urdf([0.4, 0.3], [0.5, 0.5], tip=False)))
    q = np.array([0.3, 0.6])
    expected = [
        0.4 * math.cos(0.3) + 0.3 * math.cos(0.9),
        0.4 * math.sin(0.3) + 0.3 * math.sin(0.9),
    ]
    np.testing.assert_allclose(arm.end_effector(q), expected, atol=1e-15)


def test_point_mass_on_the_axis_is_rejected(tmp_path: Path) -> None:
    text = chain_urdf([0.5, 0.5], [0.5, 0.5], com=[(0.5, 0, 0), (0.0, 0.0, 0.0)], point_mass=True)
    path = write(tmp_path, text)
    with pytest.raises(URDFError, match=re.escape(str(path)) + ".*joint2.*inertia about its axis"):
        load_arm(path)


def test_one_joint_arm(tmp_path: Path) -> None:
    arm = load_arm(write(tmp_path, chain_urdf([0.6], [1.0])))
    assert arm.n_joints == 1
    q = np.array([[0.0], [0.5], [-1.0]])
    np.testing.assert_allclose(
        arm.end_effector(q), 0.6 * np.c_[np.cos(q[:, 0]), np.sin(q[:, 0])], atol=1e-15
    )
    assert arm.segments(q).shape == (3, 1, 2, 2)
    tau = np.array([[1.0], [0.0], [-2.0]])
    batch = arm.forward_dynamics(q, np.ones_like(q), tau)
    izz = (3 * 0.03**2 + 0.36) / 12 + 0.09  # about the joint
    np.testing.assert_allclose(batch[:, 0], tau[:, 0] / izz, rtol=1e-12)
    assert arm.reach() == pytest.approx((0.6, 0.6))


def _without_link2_inertial() -> tuple[str, str]:
    start = TWO_TEXT.index('<link name="link2">')
    begin = TWO_TEXT.index("<inertial>", start)
    end = TWO_TEXT.index("</inertial>", begin) + len("</inertial>")
    return TWO_TEXT[:begin] + TWO_TEXT[end:], TWO_TEXT[begin:end]


@pytest.mark.parametrize("fixed_first", [False, True])
def test_mass_on_a_welded_tip_counts_in_any_file_order(
    tmp_path: Path, two_link: Arm, fixed_first: bool
) -> None:
    """link2 has no <inertial>; its mass sits on the tip, welded at link2's far end."""
    text, inertial = _without_link2_inertial()
    text = _replace(
        text,
        '<link name="tip"/>',
        f'<link name="tip">{inertial.replace("0.25 0 0", "-0.25 0 0")}</link>',
    )
    if fixed_first:  # the fixed joint before the revolute joint that moves its parent
        begin = text.index('<joint name="tip_joint"')
        end = text.index("</joint>", begin) + len("</joint>")
        joint = text[begin:end]
        text = _replace(
            text[:begin] + text[end:], '<joint name="joint2"', joint + '<joint name="joint2"'
        )
    arm = load_arm(write(tmp_path, text))
    rng = np.random.default_rng(8)
    q = random_q(arm, rng, 8)
    dq, tau = rng.uniform(-2, 2, q.shape), rng.uniform(-1, 1, q.shape)
    np.testing.assert_allclose(
        arm.forward_dynamics(q, dq, tau), two_link.forward_dynamics(q, dq, tau), rtol=1e-10
    )


def test_long_chain_of_fixed_links(tmp_path: Path) -> None:
    """Validation walks the tree without recursion: 2000 welded links are no problem."""
    links = "".join(
        f'<link name="f{k}"/><joint name="w{k}" type="fixed"><parent link="'
        f'{"tip" if k == 0 else f"f{k - 1}"}"/><child link="f{k}"/>'
        '<origin xyz="0.0001 0 0"/></joint>'
        for k in range(2000)
    )
    arm = load_arm(
        write(tmp_path, _replace(TWO_TEXT, '<link name="tip"/>', '<link name="tip"/>' + links))
    )
    assert arm.n_joints == 2
    np.testing.assert_allclose(arm.end_effector(np.zeros(2)), [1.2, 0.0], atol=1e-12)
    np.testing.assert_allclose(
        arm.end_effector(np.array([0.3, 0.4])),
        pin_tip(arm, np.array([0.3, 0.4]), "f1999"),
        atol=1e-12,
    )


def test_urdf_damping_is_reported_as_ignored(tmp_path):
    """Pinocchio reads <dynamics damping> but armrl does not simulate it: the user is told."""
    text = (URDF_DIR / "two_link.urdf").read_text()
    path = tmp_path / "damped.urdf"
    path.write_text(text.replace("</joint>", '<dynamics damping="0.1"/></joint>', 1))
    with pytest.warns(UserWarning, match="damping and friction are ignored"):
        load_arm(path)
