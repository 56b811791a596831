"""``armrl urdf make`` and :mod:`armrl.model.urdfgen`: generated URDFs load, at full precision.

The generated arm is checked against Pinocchio's own reading of the file (masses,
centres of mass, inertias about the centre of mass), against the closed-form
slender-rod inertias, and read back with yourdfpy.
"""

from __future__ import annotations

import numpy as np
import pytest
import yourdfpy

from armrl import load_arm
from armrl.cli import main
from armrl.model.urdfgen import planar_arm, write_planar_arm


@pytest.mark.parametrize("links", [1, 2, 3, 5])
def test_generated_arm_loads_with_the_right_bodies(tmp_path, links):
    rng = np.random.default_rng(links)
    lengths = rng.uniform(0.1, 0.6, links).tolist()
    masses = rng.uniform(0.2, 3.0, links).tolist()
    path = tmp_path / "arm.urdf"
    write_planar_arm(path, lengths, masses, radius=0.025)
    arm = load_arm(path)
    assert arm.n_joints == links
    assert arm.reach()[1] == pytest.approx(sum(lengths), rel=1e-12)
    np.testing.assert_allclose(arm.end_effector(np.zeros(links)), [sum(lengths), 0.0], atol=1e-12)
    for k, (length, mass) in enumerate(zip(lengths, masses, strict=True), start=1):
        body = arm.model.inertias[k]
        assert body.mass == mass  # bit for bit: written with repr
        np.testing.assert_allclose(body.lever, [length / 2, 0, 0], atol=1e-15)
        across = mass * (3 * 0.025**2 + length**2) / 12
        np.testing.assert_allclose(
            np.diag(body.inertia), [mass * 0.025**2 / 2, across, across], rtol=1e-13
        )
    assert len(arm.cylinders) == links


def test_generated_file_reads_back_with_yourdfpy(tmp_path):
    path = tmp_path / "arm.urdf"
    write_planar_arm(path, [0.4, 0.3], [1.0, 0.7], limits=[(-1.0, 2.0), (-2.5, 0.5)])
    robot = yourdfpy.URDF.load(str(path), load_meshes=False, build_scene_graph=False).robot
    joints = {j.name: j for j in robot.joints}
    assert joints["joint1"].limit.lower == -1.0 and joints["joint2"].limit.upper == 0.5
    assert joints["tip_joint"].type == "fixed"
    assert {link.name for link in robot.links} == {"base", "link1", "link2", "tip"}
    arm = load_arm(path)
    np.testing.assert_array_equal(arm.lower, [-1.0, -2.5])


def test_planar_arm_rejects_bad_parameters():
    with pytest.raises(ValueError, match="as many masses"):
        planar_arm([0.3, 0.3], [1.0])
    with pytest.raises(ValueError, match="finite and > 0"):
        planar_arm([0.3, -0.3], [1.0, 1.0])
    with pytest.raises(ValueError, match="lower < upper"):
        planar_arm([0.3], [1.0], limits=[(1.0, -1.0)])


def test_cli_urdf_make(tmp_path, capsys):
    out = tmp_path / "four.urdf"
    argv = [
        "urdf",
        "make",
        "--links",
        "4",
        "--lengths",
        "0.3",
        "0.3",
        "0.2",
        "0.2",
        "--masses",
        "1",
        "1",
        "0.8",
        "0.8",
        "--radius",
        "0.02",
        "-o",
        str(out),
    ]
    assert main(argv) == 0
    assert "4 links" in capsys.readouterr().out
    assert load_arm(out).n_joints == 4
    assert main(["urdf", "make", "--links", "2", "--lengths", "0.3", "-o", str(out)]) == 2
    assert "--lengths and --masses need 2 values" in capsys.readouterr().err
