"""``armrl crosscheck``: armrl against PyBullet (and MuJoCo) on every URDF and on generated arms.

The check is run through its Python API (:func:`armrl.tools.crosscheck.run_crosscheck`)
on every URDF under ``urdf/`` and on random 2..5-link arms written by
:func:`armrl.model.urdfgen.write_planar_arm`, each in a scene with obstacles, and once
through ``armrl.cli.main``.  Each run must stay within the default tolerances
and must not be vacuous (the arms move, some configurations touch an obstacle,
some do not).  A PyBullet copy with wrong masses or shifted obstacles must make
it fail, with exit code 1 from the command line.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from armrl import cli, load_arm
from armrl.model.scene import scene_from_table
from armrl.model.urdfgen import write_planar_arm
from armrl.tools import crosscheck as cc

pytest.importorskip("pybullet")

URDF_DIR = Path(__file__).resolve().parents[1] / "urdf"
URDFS = sorted(URDF_DIR.glob("*.urdf"))
TOL = cc.Tolerances()
# PyBullet rounds box edges and the rims of cylinders with its 1 mm collision margin: a
# rounded corner lies (sqrt(2) - 1) mm further out, twice when two corners meet
MARGIN_ERROR = 2 * (math.sqrt(2) - 1) * 1e-3


def check_figures(report: dict) -> None:
    """Every figure within the default tolerances, and the comparison not vacuous."""
    assert report["failures"] == [], report["failures"]
    dyn, col = report["dynamics"], report["collision"]
    assert dyn["states"] >= report["trajectories"] * dyn["control_steps"]
    assert dyn["acceleration_pybullet"] < TOL.acceleration
    assert dyn["max_acceleration"] > 1.0  # the torques really accelerate the arm
    for mode in ("torque", "position"):
        entry = dyn[mode]
        assert entry["ended_early"] == 0
        assert entry["max_angle_change"] > 0.3  # the arm really moved
        assert entry["max_speed"] < 90.0  # far from any speed bound
        for engine in ("pybullet", "mujoco") if report["mujoco"] else ("pybullet",):
            worst = entry[engine][-1]
            assert max(worst["q"], worst["dq"]) < TOL.trajectory, (mode, engine, worst)
    if report["mujoco"]:
        assert dyn["acceleration_mujoco"] < TOL.acceleration
    assert 0 < col["in_contact"] < col["configurations"]
    assert col["disagreements"] == 0
    assert col["fcl_any_vs_distances"] == 0
    assert col["skipped"] < 0.05 * col["configurations"]
    assert col["max_distance_error"] < TOL.distance
    low, high = col["signed_error_range"]
    assert -1e-5 < low and high < MARGIN_ERROR + 1e-5, (low, high)


def test_urdf_folder_is_not_empty() -> None:
    assert URDF_DIR / "two_link.urdf" in URDFS


@pytest.mark.parametrize("urdf", URDFS, ids=[u.name for u in URDFS])
def test_urdf_folder(urdf: Path) -> None:
    """The URDF alone: a scene without obstacles, random obstacles for the collision part."""
    report = cc.run_crosscheck(urdf=urdf, trajectories=6, configurations=200, seed=1)
    assert report["collision"]["generated_obstacles"]
    check_figures(report)


def generated_scene(folder: Path, n: int, seed: int, dt: float = 0.002, substeps: int = 25):
    """A random ``n``-link arm with a circle and a box within its reach, away from the goal.

    The time step is 2 ms (control period 0.05 s, as in the default scene): at the default
    scene's 5 ms the PD law's explicit damping ``-k2 dq`` is unstable for light distal links
    (effective inertia below ``k2 dt / 2``), and the trajectories become chaotic
    (:func:`test_chaotic_trajectories_are_flagged`).
    """
    rng = np.random.default_rng(1000 + 10 * n + seed)
    lengths = rng.uniform(0.2, 0.6, n)
    masses = rng.uniform(0.3, 1.5, n)
    write_planar_arm(
        folder / "arm.urdf",
        lengths.tolist(),
        masses.tolist(),
        radius=float(rng.uniform(0.02, 0.05)),
        name=f"arm{n}",
    )
    reach = float(lengths.sum())
    obstacles = []
    for k, phi in enumerate(rng.uniform(0.6, 0.9, 2) * np.array([math.pi, -math.pi])):
        r = rng.uniform(0.4, 0.8) * reach
        center = [r * math.cos(phi), r * math.sin(phi)]
        size = float(rng.uniform(0.06, 0.12)) * reach
        if k == 0:
            obstacles.append({"name": "post", "kind": "circle", "center": center, "radius": size})
        else:
            obstacles.append(
                {
                    "name": "wall",
                    "kind": "box",
                    "center": center,
                    "size": [size, 2 * size],
                    "angle": float(rng.uniform(-1.0, 1.0)),
                }
            )
    table = {
        "name": f"arm{n}",
        "urdf": "arm.urdf",
        "sim": {"dt": dt, "substeps": substeps},
        "goal": {"position": [0.6 * reach, 0.0], "tolerance": 0.02},
        "obstacles": obstacles,
    }
    return scene_from_table(table, base=folder)


@pytest.mark.parametrize("n", [2, 3, 4, 5])
@pytest.mark.parametrize("seed", [0, 1])
def test_generated_arms(tmp_path: Path, n: int, seed: int) -> None:
    scene = generated_scene(tmp_path, n, seed)
    report = cc.run_crosscheck(scene, trajectories=6, configurations=200, seed=seed)
    assert not report["collision"]["generated_obstacles"]
    assert report["collision"]["pairs"] == 2 * n  # one cylinder per link, two obstacles
    assert report["joints"] == n
    check_figures(report)


def test_chaotic_trajectories_are_flagged(tmp_path: Path) -> None:
    """A light 2-link arm at the paper's 5 ms step: under the PD law the arm rings at tens of
    rad/s and a 1e-12 rad change of the start grows to O(1), so rounding alone makes armrl,
    PyBullet and MuJoCo part; the accelerations still agree, and the failure says why."""
    scene = generated_scene(tmp_path, 2, 1, dt=0.005, substeps=10)
    report = cc.run_crosscheck(scene, trajectories=6, configurations=50, seed=1)
    dyn = report["dynamics"]
    assert dyn["acceleration_pybullet"] < TOL.acceleration
    torque = dyn["torque"]["pybullet"][-1]
    assert max(torque["q"], torque["dq"]) < TOL.trajectory  # torque mode is fine
    assert dyn["position"]["max_speed"] > 50.0
    assert dyn["position"]["nudge_growth"][-1]["dq"] > 1e10
    assert report["failures"], "the divergence must still be reported"
    assert all("position trajectory" in f and "chaotic" in f for f in report["failures"])


def test_cli_json_on_the_packaged_scene(capfd) -> None:
    """``armrl crosscheck --json``: clean JSON on standard output (PyBullet's own prints
    kept out of it), exit code 0."""
    code = cli.main(["crosscheck", "--json", "--trajectories", "4", "--configurations", "200"])
    out, _ = capfd.readouterr()
    report = json.loads(out)
    assert code == 0, report["failures"]
    assert report["scene"].endswith("paper.toml")
    assert len(report["collision"]["obstacles"]) == 3  # the scene's own obstacles
    check_figures(report)


def test_cli_table(tmp_path: Path, capfd) -> None:
    scene = generated_scene(tmp_path, 3, 0)
    args = ["--urdf", str(scene.arm.path), "--trajectories", "2", "--seconds", "0.3"]
    code = cli.main(["crosscheck", *args, "--configurations", "50"])
    out, _ = capfd.readouterr()
    assert code == 0, out
    assert "ABA vs pybullet" in out and "contact disagreements" in out
    assert out.rstrip().endswith("ok: every figure within its tolerance")


def test_wrong_masses_fail() -> None:
    """1 % more mass in PyBullet's links: accelerations and trajectories fail, collisions not."""
    report = cc.run_crosscheck(
        urdf=URDF_DIR / "two_link.urdf",
        trajectories=2,
        seconds=0.3,
        configurations=50,
        perturb=cc.Perturbation(mass_scale=1.01),
    )
    text = " ".join(report["failures"])
    assert "acceleration error vs pybullet" in text
    assert "torque trajectory divergence vs pybullet" in text
    assert "position trajectory divergence vs pybullet" in text
    assert "mujoco" not in text  # MuJoCo loads the file itself: it still agrees
    assert "collision" not in text and "distance" not in text
    assert report["dynamics"]["acceleration_pybullet"] > 1e-3


def test_shifted_obstacles_fail() -> None:
    report = cc.run_crosscheck(
        urdf=URDF_DIR / "two_link.urdf",
        trajectories=1,
        seconds=0.1,
        configurations=300,
        perturb=cc.Perturbation(obstacle_shift=0.05),
    )
    col = report["collision"]
    assert col["disagreements"] > 0
    assert col["max_distance_error"] > 0.01
    assert any("collision disagreements" in f for f in report["failures"])
    assert any("distance error" in f for f in report["failures"])
    assert not any("acceleration" in f or "trajectory" in f for f in report["failures"])


def test_cli_exit_code_of_a_wrong_model(capfd) -> None:
    args = [
        "crosscheck",
        "--urdf",
        str(URDF_DIR / "two_link.urdf"),
        "--trajectories",
        "1",
        "--seconds",
        "0.2",
        "--configurations",
        "30",
    ]
    assert cli.main([*args, "--perturb-mass", "1.001"]) == 1
    out, _ = capfd.readouterr()
    assert "FAILED:" in out and "acceleration error vs pybullet" in out
    # a tolerance tighter than rounding fails too: the figures are real numbers, not zeros
    assert cli.main([*args, "--accel-tol", "1e-18", "--json"]) == 1
    report = json.loads(capfd.readouterr()[0])
    assert report["dynamics"]["acceleration_pybullet"] > 0.0
    assert report["tolerances"]["acceleration"] == 1e-18


def test_mujoco_is_optional(monkeypatch) -> None:
    """Without MuJoCo the check skips it cleanly and says so."""
    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco now fails
    report = cc.run_crosscheck(
        urdf=URDF_DIR / "two_link.urdf", trajectories=1, seconds=0.2, configurations=30
    )
    assert report["mujoco"] is None and report["failures"] == []
    assert "acceleration_mujoco" not in report["dynamics"]
    assert "mujoco" not in report["dynamics"]["torque"]
    assert "MuJoCo not installed" in cc.format_report(report)


def test_mujoco_agrees_when_installed() -> None:
    pytest.importorskip("mujoco")
    report = cc.run_crosscheck(
        urdf=URDF_DIR / "two_link.urdf", trajectories=2, seconds=0.5, configurations=30
    )
    dyn = report["dynamics"]
    assert report["mujoco"] and "mujoco_error" not in dyn
    assert dyn["acceleration_mujoco"] < TOL.acceleration
    for mode in ("torque", "position"):
        assert dyn[mode]["mujoco"][-1]["dq"] < TOL.trajectory


def test_dynamics_copy_widens_limits_only(tmp_path: Path) -> None:
    """The dynamics part runs a copy of the URDF: limits widened, visuals dropped, the rest
    (masses, inertias, geometry) as in the file."""
    copy = cc.dynamics_copy(URDF_DIR / "two_link.urdf", tmp_path)
    ours, theirs = load_arm(URDF_DIR / "two_link.urdf"), load_arm(copy)
    assert (theirs.lower == -cc.WIDE_LIMIT).all() and (theirs.upper == cc.WIDE_LIMIT).all()
    assert "<visual" not in copy.read_text()
    for a, b in zip(ours.model.inertias, theirs.model.inertias, strict=True):
        np.testing.assert_array_equal(a.matrix(), b.matrix())
    np.testing.assert_array_equal(ours.effort, theirs.effort)


@pytest.mark.filterwarnings("ignore:.*damping and friction are ignored")
def test_pybullet_copy_has_no_damping_and_no_speed_clamp(tmp_path: Path) -> None:
    """One PyBullet step of a URDF with ``<dynamics damping>`` at 150 rad/s is armrl's
    semi-implicit Euler step without damping: the damping is off and the 100 rad/s clamp
    lifted (``maxJointVelocity`` in the same call as ``jointDamping`` would undo the
    former), and the whole check passes on such a file."""
    text = (URDF_DIR / "two_link.urdf").read_text()
    path = tmp_path / "damped.urdf"
    path.write_text(text.replace("<limit ", '<dynamics damping="0.5" friction="0.3"/><limit '))
    arm = load_arm(path)
    assert (arm.model.damping == 0.5).all()  # Pinocchio reads it; armrl's ABA ignores it
    dt, q, dq = 1e-3, np.array([0.1, 0.2]), np.array([150.0, 0.0])
    bullet = cc.Bullet(path, arm, dt, (0.0, 0.0, 0.0), cc.Perturbation())
    try:
        bullet.set_state(q, dq)
        bullet.step([0.0, 0.0])
        q1, dq1 = bullet.state()
    finally:
        bullet.close()
    expected = dq + dt * arm.forward_dynamics(q, dq, np.zeros(2))
    np.testing.assert_allclose(dq1, expected, rtol=0, atol=1e-10)
    np.testing.assert_allclose(q1, q + dt * expected, rtol=0, atol=1e-12)
    report = cc.run_crosscheck(urdf=path, trajectories=2, seconds=0.5, configurations=50)
    assert report["failures"] == []


def test_without_pybullet_the_cli_says_so(monkeypatch, capfd) -> None:
    monkeypatch.setitem(sys.modules, "pybullet", None)  # import pybullet now fails
    assert cli.main(["crosscheck", "--trajectories", "1", "--seconds", "0.1"]) == 2
    assert "needs PyBullet, a dependency of armrl: pip install pybullet" in capfd.readouterr()[1]
