"""Real planar URDFs as packages ship them, from file to trained agent (issue 14).

PyBullet's bundled ``pendulum5.urdf`` (five ``continuous`` joints about world x, point
masses, no torque limits) and ``TwoJointRobot_w_fixedJoints.urdf`` (a horizontal arm with
fixed joints mid-chain), and example-robot-data's ``double_pendulum_simple.urdf``
(a vertical plane, revolute limits ``0 0``, ``effort="0"``) and its two variants with
``package://`` STL meshes (one with ``continuous`` joints) go through the whole pipeline:
``info``, ``train`` (all four experiments, a few trials each), ``evaluate``,
``crosscheck`` against PyBullet (and MuJoCo, if installed) under gravity, and
``view --html``.  Each scene is written here: the destination a point the arm reaches,
``sim.max_torque`` for the joints whose URDF gives none.
"""

from __future__ import annotations

import json
import re
import sysconfig
import warnings
from pathlib import Path

import numpy as np
import pybullet_data
import pytest
import tomli_w

import armrl
from armrl.cli import main

ERD = (
    Path(sysconfig.get_paths()["purelib"])
    / "cmeel.prefix/share/example-robot-data/robots/double_pendulum_description/urdf"
)
ARMS = {
    "pendulum5": Path(pybullet_data.getDataPath()) / "pendulum5.urdf",
    "two_joint_robot": Path(pybullet_data.getDataPath()) / "TwoJointRobot_w_fixedJoints.urdf",
    "double_pendulum_simple": ERD / "double_pendulum_simple.urdf",
    "double_pendulum": ERD / "double_pendulum.urdf",  # package:// STL collision meshes
    "double_pendulum_continuous": ERD / "double_pendulum_continuous.urdf",
}
EXPECTED = {  # joints, joints without limits, plane normal (world), gravity in the plane
    "pendulum5": (5, 5, [1.0, 0.0, 0.0], [0.0, -9.81]),
    "two_joint_robot": (2, 0, [0.0, 0.0, 1.0], [0.0, 0.0]),
    "double_pendulum_simple": (2, 2, [1.0, 0.0, 0.0], [0.0, -9.81]),
    "double_pendulum": (2, 2, [1.0, 0.0, 0.0], [0.0, -9.81]),
    "double_pendulum_continuous": (2, 2, [1.0, 0.0, 0.0], [0.0, -9.81]),
}


def _load(path: Path) -> armrl.Arm:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # damping ignored; limits "0 0" taken as none
        return armrl.load_arm(path)


@pytest.fixture(scope="module", params=sorted(ARMS))
def real(request, tmp_path_factory) -> tuple[str, armrl.Arm, Path]:
    name, path = request.param, ARMS[request.param]
    if not path.is_file():
        pytest.skip(f"{path} is not installed")
    arm = _load(path)
    goal = arm.end_effector(np.clip(np.full(arm.n_joints, 0.4), arm.lower, arm.upper))
    folder = tmp_path_factory.mktemp(name)
    scene = folder / "scene.toml"
    table = {
        "name": name,
        "urdf": str(path),
        "sim": {"max_torque": 20.0},
        "goal": {"position": goal.tolist(), "tolerance": 0.05 * arm.reach()[1]},
    }
    scene.write_text(tomli_w.dumps(table))
    return name, arm, scene


def test_the_arm_loads_as_its_package_ships_it(real):
    name, arm, _ = real
    joints, unlimited, normal, gravity = EXPECTED[name]
    assert arm.n_joints == joints and int(arm.continuous.sum()) == unlimited
    np.testing.assert_allclose(np.abs(arm.plane[2]), normal, atol=1e-12)
    np.testing.assert_allclose(arm.model.gravity.linear[:2], gravity, atol=1e-12)


def test_info_train_evaluate_and_view(real, tmp_path, capsys):
    name, arm, scene = real
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["info", "--scene", str(scene)]) == 0
        assert "plane:" in capsys.readouterr().out
        for experiment in ("ahc-pos", "ahc-tor", "q-pos", "q-tor"):
            run = tmp_path / experiment
            argv = ["train", experiment, "--scene", str(scene), "--cycles", "1", "--trials", "3"]
            assert main([*argv, "--out", str(run)]) == 0, capsys.readouterr().err
            summary = json.loads((run / "summary.json").read_text())
            assert summary["cycles"] == 1
        capsys.readouterr()
        assert main(["evaluate", str(tmp_path / "q-pos"), "--trials", "3"]) == 0
        assert "greedy" in capsys.readouterr().out
        page = tmp_path / "replay.html"
        assert main(["view", str(tmp_path / "ahc-tor"), "--trials", "1", "--html", str(page)]) == 0
    assert page.stat().st_size > 10_000


def test_crosscheck_under_gravity(real, capsys):
    name, arm, scene = real
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # PyBullet collides a link's mesh as its convex hull, coal as the mesh itself:
        # their distances part by up to the hull's gap (1.2 cm on these pendulums), while
        # every contact decision must still agree
        meshes = name in ("double_pendulum", "double_pendulum_continuous")
        hull = ["--distance-tol", "0.02"] if meshes else []
        code = main(
            ["crosscheck", "--scene", str(scene), "--trajectories", "2", "--seconds", "0.3",
             "--configurations", "30", "--json", *hull]
        )  # fmt: skip
    report = json.loads(capsys.readouterr().out)
    assert report["gravity"] == [0.0, 0.0, -9.81]
    # TwoJointRobot: MuJoCo refuses link_1's inertia (no rigid body's), and PyBullet's
    # accelerations part from Pinocchio's by about 0.7 (relative); why is not established:
    # the tensor breaks the triangle inequality and has large products (ixy = 0.0125)
    if name == "two_joint_robot":
        assert code == 1 and "mujoco_error" in report["dynamics"]
        assert any("acceleration error vs pybullet" in f for f in report["failures"])
        with pytest.warns(UserWarning, match="link 'link_1'.*triangle inequality"):
            armrl.load_arm(ARMS[name])
    else:
        assert code == 0, report["failures"]
        assert report["collision"]["disagreements"] == 0


def test_an_arm_without_collision_cylinders_is_drawn_as_its_skeleton():
    """pendulum5 has spheres only: Figure 2 draws it joint to joint and on to the bob."""
    arm = _load(ARMS["pendulum5"])
    q = np.full(5, 0.3)
    segments = arm.segments(q)
    assert segments.shape == (5, 2, 2)
    np.testing.assert_allclose(segments[-1, 1], arm.end_effector(q), atol=1e-12)
    np.testing.assert_allclose(segments[1:, 0], segments[:-1, 1], atol=1e-12)  # a chain


# -- a generated arm with every oddity at once ----------------------------------------------------
EDGE_MOUNTS = {"minus_y": (np.pi / 2, 0.0, 0.0), "rotated_base": (np.pi / 2, 0.0, 0.3)}


def edge_arm(folder: Path, rpy) -> tuple[Path, Path]:
    """A vertical three-link arm hung from a mount turned by ``rpy`` (axes along world -y,
    or that turned about z: a rotated base): ``package://`` STL visuals, a box collision
    on link 2, a ``continuous`` wrist and fixed joints mid-chain (flanges).  Returns the
    URDF and the folder that holds its package."""
    from armrl.model.urdfgen import write_cylinder_stl

    from chains import chain_urdf

    packages = folder / "ws"
    (packages / "edgepkg" / "meshes").mkdir(parents=True)
    write_cylinder_stl(packages / "edgepkg" / "meshes" / "link.stl", 0.03, 0.3)
    text = chain_urdf([0.4, 0.35, 0.25], [0.6, 0.5, 0.3], flange=True, lower=-2.5, upper=2.5)
    mount = (
        '<link name="world"/><joint name="mount" type="fixed"><parent link="world"/>'
        f'<child link="base"/><origin xyz="0 0 0.5" rpy="{" ".join(map(repr, rpy))}"/></joint>'
    )
    text = text.replace('<link name="base"/>', mount + '<link name="base"/>', 1)
    for k in (1, 2, 3):  # a package:// visual on every link
        text = text.replace(
            f'<link name="link{k}">\n',
            f'<link name="link{k}">\n    <visual><origin xyz="0.15 0 0" rpy="0 {np.pi / 2!r} 0"/>'
            '<geometry><mesh filename="package://edgepkg/meshes/link.stl"/></geometry></visual>\n',
            1,
        )
    link2 = text.index('<link name="link2">')
    box = text.index('<cylinder radius="0.03" length="0.35"/>', link2)
    text = text[:box] + '<box size="0.06 0.06 0.35"/>' + text[box + 39 :]
    text, count = LIMIT3.subn(r"\1continuous\2", text)
    assert count == 1 and "<box" in text and text.count("package://") == 3
    path = folder / "edge.urdf"
    path.write_text(text)
    return path, packages


LIMIT3 = re.compile(r'(<joint name="joint3" type=")revolute(">.*?)<limit [^>]*/>', re.S)


@pytest.mark.parametrize("mount", sorted(EDGE_MOUNTS))
def test_every_oddity_at_once_through_the_pipeline(tmp_path, capsys, mount):
    path, packages = edge_arm(tmp_path, EDGE_MOUNTS[mount])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the box: the Pinocchio backend, with a warning
        arm = armrl.load_arm(path, package_dirs=[packages])
        axis = np.array([np.sin(0.3), -np.cos(0.3), 0.0]) if mount == "rotated_base" else [0, -1, 0]
        np.testing.assert_allclose(arm.plane[2], axis, atol=1e-12)
        assert arm.continuous.tolist() == [False, False, True] and arm.n_joints == 3
        goal = arm.end_effector(np.array([0.4, 0.4, 0.4]))
        scene = tmp_path / "scene.toml"
        scene.write_text(tomli_w.dumps({
            "urdf": str(path), "package_dirs": [str(packages)],
            "sim": {"max_torque": 10.0},  # the wrist's: it has no <limit>
            "goal": {"position": goal.tolist(), "tolerance": 0.05},
            "obstacles": [{"name": "post", "kind": "circle", "center": [-0.5, -0.4],
                           "radius": 0.1}],
        }))  # fmt: skip
        assert main(["info", "--scene", str(scene)]) == 0
        out = capsys.readouterr().out
        assert "plane: normal" in out and "joint3: no limits" in out
        for experiment in ("ahc-pos", "ahc-tor", "q-pos", "q-tor"):
            run = tmp_path / experiment
            argv = ["train", experiment, "--scene", str(scene), "--cycles", "1", "--trials", "3"]
            assert main([*argv, "--out", str(run)]) == 0, capsys.readouterr().err
        assert main(["evaluate", str(tmp_path / "q-tor"), "--trials", "3"]) == 0
        page = tmp_path / "replay.html"
        assert main(["view", str(tmp_path / "ahc-pos"), "--trials", "1", "--html", str(page)]) == 0
        capsys.readouterr()
        # a light wrist at 5 ms is chaotic: judged over 0.1 s, as the report advises
        code = main(["crosscheck", "--scene", str(scene), "--trajectories", "2", "--seconds",
                     "0.3", "--horizon", "0.1", "--configurations", "30", "--json"])  # fmt: skip
    report = json.loads(capsys.readouterr().out)
    assert code == 0, report["failures"]
    assert report["dynamics"]["acceleration_pybullet"] < 1e-9
    assert page.stat().st_size > 10_000


def test_crosscheck_of_a_urdf_alone_without_torque_limits():
    """``armrl crosscheck --urdf`` on example-robot-data's pendulum (``effort="0"``), with no
    scene to give ``sim.max_torque``: the check's own torque bound applies."""
    path = ARMS["double_pendulum_simple"]
    if not path.is_file():
        pytest.skip(f"{path} is not installed")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        code = main(["crosscheck", "--urdf", str(path), "--trajectories", "2", "--seconds",
                     "0.2", "--configurations", "20", "--json"])  # fmt: skip
    assert code == 0
