"""The cross-check's inputs: a scene for a bare URDF, random obstacles and configurations."""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from armrl.model.arm import Arm, load_arm
from armrl.model.collision import Obstacle
from armrl.model.scene import Scene, scene_from_table
from armrl.tools.scenemake import choose_dynamics


def scene_for_urdf(
    urdf: str | os.PathLike, package_dirs: Iterable[str | os.PathLike] = ()
) -> Scene:
    """A scene of the URDF alone: no obstacles, default timing and gains, a reachable goal;
    ``package_dirs`` are searched first for its ``package://`` packages.  An arm whose URDF
    gives a joint no torque limit gets the time step, gains and ``sim.max_torque`` that
    ``armrl scene make`` would choose (:func:`armrl.tools.scenemake.choose_dynamics`):
    such arms (example-robot-data's) are often too light for the default time step."""
    urdf, package_dirs = Path(urdf), tuple(package_dirs)
    arm = load_arm(urdf, package_dirs=package_dirs)
    inner, outer = arm.reach()
    goal = arm.base_xy + np.array([(inner + outer) / 2, 0.0])
    table = {
        "name": urdf.stem,
        "urdf": urdf.name,
        "goal": {"position": goal.tolist(), "tolerance": 0.01},
    }
    if (arm.effort <= 0).any():
        dyn = choose_dynamics(arm, np.random.default_rng(0), 0.05 * outer)
        table["sim"] = {"dt": dyn.dt, "substeps": dyn.substeps, "max_torque": dyn.max_torque}
        table["pd"] = {"k1": dyn.k1, "k2": dyn.k2}
    return scene_from_table(table, base=urdf.parent, package_dirs=package_dirs)


def random_obstacles(arm: Arm, rng: np.random.Generator, count: int = 3) -> tuple[Obstacle, ...]:
    """``count`` circles and boxes within the arm's reach, clear of its base."""
    inner, outer = arm.reach()
    base = arm.base_xy
    out: list[Obstacle] = []
    while len(out) < count:
        r = rng.uniform(max(inner, 0.3 * outer), 0.9 * outer)
        phi = rng.uniform(-math.pi, math.pi)
        center = base + r * np.array([math.cos(phi), math.sin(phi)])
        size = rng.uniform(0.05, 0.15) * outer
        if len(out) % 2 == 0:
            o = Obstacle(f"circle{len(out)}", "circle", tuple(center.tolist()), radius=size)
        else:
            o = Obstacle(
                f"box{len(out)}",
                "box",
                tuple(center.tolist()),
                size=(2 * size, float(rng.uniform(0.5, 2.0)) * size),
                angle=float(rng.uniform(-math.pi, math.pi)),
            )
        if not o.contains(base, margin=0.1 * outer):
            out.append(o)
    return tuple(out)


def sample_q(arm: Arm, rng: np.random.Generator, count: int) -> np.ndarray:
    """``count`` configurations ``(count, n)`` uniform within the joint limits (and +-pi)."""
    lo, hi = np.maximum(arm.lower, -math.pi), np.minimum(arm.upper, math.pi)
    return rng.uniform(lo, hi, (count, arm.n_joints))
