"""The whole cross-check, :func:`run_crosscheck`."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from armrl.model.scene import Scene, load_scene
from armrl.tools.crosscheck.collisions import check_collisions
from armrl.tools.crosscheck.dynamics import check_dynamics
from armrl.tools.crosscheck.engines import Perturbation, load_mujoco
from armrl.tools.crosscheck.inputs import scene_for_urdf
from armrl.tools.crosscheck.report import Tolerances, failures


def run_crosscheck(
    scene: Scene | str | os.PathLike | None = None,
    urdf: str | os.PathLike | None = None,
    package_dirs: Iterable[str | os.PathLike] = (),
    trajectories: int = 8,
    seconds: float = 1.0,
    seed: int = 0,
    configurations: int = 300,
    band: float = 1e-3,
    tolerances: Tolerances | None = None,
    perturb: Perturbation | None = None,
    use_mujoco: bool = True,
) -> dict:
    """Cross-check armrl against PyBullet (and MuJoCo); see :mod:`armrl.tools.crosscheck`.

    Parameters
    ----------
    scene
        A :class:`~armrl.model.scene.Scene` or a scene file.  Without it, the scene of
        ``urdf`` alone (:func:`scene_for_urdf`), or the packaged default scene.
    urdf
        With ``scene``: use this URDF instead of the scene's.
    package_dirs
        Folders searched first for the URDF's ``package://`` packages
        (:func:`armrl.model.packages.package_dirs`); not with a Scene object.
    trajectories
        Random start states ``K`` (lanes of the batch).
    seconds
        Duration ``T`` of each trajectory.
    seed
        Seed of every random draw.
    configurations
        Random configurations of the collision part.
    band
        Skip configurations within this distance (m) of contact in either checker.
    tolerances
        Limits of the figures (default :class:`Tolerances`).
    perturb
        A deliberate fault in the PyBullet copy (test hook).
    use_mujoco
        Also compare with MuJoCo when it is importable.

    Returns
    -------
    dict
        JSON-ready figures; ``"failures"`` lists every figure above its tolerance.
    """
    tolerances = tolerances or Tolerances()
    perturb = perturb or Perturbation()
    if trajectories < 1 or configurations < 1 or not seconds > 0:
        raise ValueError("trajectories, configurations and seconds must be positive")
    if isinstance(scene, Scene):
        if urdf is not None or tuple(package_dirs):
            raise ValueError("give a Scene object or a URDF and package folders, not both")
    elif scene is None and urdf is not None:
        scene = scene_for_urdf(urdf, package_dirs)
    else:
        scene = load_scene(scene, urdf=urdf, package_dirs=package_dirs)
    mujoco = load_mujoco() if use_mujoco else None
    rng = np.random.default_rng(seed)
    report: dict = {
        "urdf": str(scene.arm.path.resolve()),
        "scene": str(Path(scene.path).resolve()) if scene.path else None,
        "joints": scene.arm.n_joints,
        "trajectories": trajectories,
        "seconds": seconds,
        "seed": seed,
        "dt": scene.config.sim.dt,
        "substeps": scene.config.sim.substeps,
        "gravity": list(scene.config.sim.gravity),  # world frame, as PyBullet and MuJoCo get it
        "plane": scene.arm.plane.tolist(),  # world -> the arm's plane frame
        "mujoco": getattr(mujoco, "__version__", None),
        "perturbation": dataclasses.asdict(perturb),
        "tolerances": dataclasses.asdict(tolerances),
    }
    report["dynamics"] = check_dynamics(
        scene, trajectories, seconds, tolerances.horizon, rng, perturb, mujoco
    )
    report["collision"] = check_collisions(scene, configurations, band, rng, perturb)
    report["failures"] = failures(report, tolerances)
    return report
