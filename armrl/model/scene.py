"""Scenes: an arm, its obstacles, the destination and the task's constants, from TOML.

A scene file looks like ``scenes/paper.toml``::

    name = "paper"
    urdf = "../urdf/two_link.urdf"     # relative to the scene file

    [sim]
    dt = 0.005             # integration time step (s)
    substeps = 10          # integration steps per control step (control period 0.05 s)
    max_steps = 100        # control steps per trial (the paper's 100)

    [pd]                   # Eq. 7: tau = k1 * dtheta - k2 * dtheta_dot
    k1 = 100.0
    k2 = 3.0

    [goal]
    position = [0.55, 0.45]
    tolerance = 0.05

    [[obstacles]]
    name = "pillar"
    kind = "circle"        # or "box", with size = [w, h] and angle (rad)
    center = [0.1, 0.55]
    radius = 0.12

A URDF whose meshes are ``package://NAME/...`` URIs (a ROS package's, or
example-robot-data's) finds the package folders in the scene's optional
``package_dirs = ["dir", ...]``: folders relative to the scene file, each the package
folder ``NAME`` itself or one that holds it (up to three levels down).  They are searched
after ``--package-dir`` and before ``ROS_PACKAGE_PATH`` and the installed description
packages (:mod:`armrl.model.packages`).

Every key is checked: unknown keys and out-of-range values raise
:class:`~armrl.errors.SceneError` naming the file and the key.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from armrl.config import field, from_table, read_toml
from armrl.errors import ConfigError, SceneError
from armrl.model.arm import Arm, load_arm
from armrl.model.collision import CollisionChecker, Obstacle
from armrl.model.data import data_path, packaged_names, resolve


@dataclass(frozen=True)
class SimConfig:
    """Integration and trial timing."""

    dt: float = field(0.005, gt=0.0, le=0.1, doc="integration time step (s)")
    substeps: int = field(10, ge=1, le=1000, doc="integration steps per control step")
    max_steps: int = field(100, ge=1, doc="control steps before a trial is truncated")
    gravity: tuple[float, float, float] = field(
        (0.0, 0.0, -9.81), doc="world gravity (m/s^2); its part in the arm's plane acts on it"
    )
    max_speed: float = field(100.0, gt=0.0, doc="hard joint-speed bound (rad/s): a blow-up")
    max_torque: float | None = field(
        None, gt=0.0, doc="torque limit (Nm) of joints whose URDF gives none (effort 0)"
    )
    max_position_change: float = field(1.0, gt=0.0, doc="clip of position actions (rad)")
    start_margin: float = field(0.05, ge=0.0, doc="clearance of random starts from limits (rad)")


@dataclass(frozen=True)
class PDConfig:
    """Gains of the PD position controller, Eq. 7."""

    k1: float = field(100.0, gt=0.0, doc="proportional gain (Nm/rad)")
    k2: float = field(3.0, ge=0.0, doc="derivative gain (Nm s/rad)")


@dataclass(frozen=True)
class GoalConfig:
    """The destination of the end effector."""

    position: tuple[float, float] = field((0.55, 0.45), doc="destination (m)")
    tolerance: float = field(0.05, gt=0.0, doc="radius within which it counts as reached (m)")


@dataclass(frozen=True)
class RewardConfig:
    """The reinforcement schedule of the paper's section 3."""

    goal: float = field(0.5, doc="r at the destination: goal + goal_slow * exp(-sum|dtheta|)")
    goal_slow: float = field(0.5, doc="bonus for reaching the destination at low speed")
    collision_gain: float = field(0.025, ge=0.0, doc="r = -collision_gain * |dtheta_i|")
    collision_floor: float = field(-0.30, le=0.0, doc="most negative collision reward")
    speed_limit: float = field(10.0, gt=0.0, doc="speed above which r = speed_penalty (rad/s)")
    speed_penalty: float = field(-0.05, le=0.0, doc="reward for excessive speed")


@dataclass(frozen=True)
class ObstacleConfig:
    """One obstacle table of the scene file."""

    name: str = field("")
    kind: str = field("circle", choices=("circle", "box"))
    center: tuple[float, float] = field((0.0, 0.0))
    radius: float | None = field(None, gt=0.0)
    size: tuple[float, float] | None = field(None, gt=0.0)
    angle: float = field(0.0)


@dataclass(frozen=True)
class EnvConfig:
    """The Gymnasium interface's action scale (:mod:`armrl.envs.spaces`)."""

    max_torque: float | None = field(
        None,
        gt=0.0,
        doc="torque (Nm) of a torque action of 1 in ArmEnv and ArmVectorEnv (default: from "
        "the arm, armrl.envs.spaces.default_max_torque)",
    )


@dataclass(frozen=True)
class SceneConfig:
    """A whole scene file."""

    name: str = field("scene")
    urdf: str = field("", doc="the arm's URDF, relative to the scene file")
    tip_frame: str | None = field(None, doc="frame of the end effector (default: automatic)")
    package_dirs: tuple[str, ...] = field(
        (),
        doc="folders of the URDF's package:// packages, relative to the scene file "
        "(searched after --package-dir, before ROS_PACKAGE_PATH and installed packages)",
    )
    sim: SimConfig = field(SimConfig())
    pd: PDConfig = field(PDConfig())
    goal: GoalConfig = field(GoalConfig())
    reward: RewardConfig = field(RewardConfig())
    env: EnvConfig = field(EnvConfig())
    obstacles: tuple[ObstacleConfig, ...] = field(())


DEFAULT_SCENE = data_path("scenes", "paper.toml")


class Scene:
    """An arm with obstacles, a destination and the task's constants.

    Attributes
    ----------
    config
        The validated :class:`SceneConfig`.
    path
        The scene file (``None`` for scenes built in code).
    arm
        The loaded :class:`~armrl.model.arm.Arm`.
    obstacles
        The :class:`~armrl.model.collision.Obstacle` tuple.
    goal
        Destination ``(2,)``.
    package_dirs
        The folders searched first for the URDF's ``package://`` packages: the
        ``package_dirs`` argument, then the scene's (made absolute from ``base``).
    """

    def __init__(
        self,
        config: SceneConfig,
        base: Path | None = None,
        path: Path | None = None,
        urdf: str | os.PathLike | None = None,
        package_dirs: Iterable[str | os.PathLike] = (),
    ) -> None:
        where = str(path) if path else "scene"
        self.config, self.path = config, path
        if urdf is not None:  # a path from here, or a packaged arm's name
            urdf_path = resolve("urdf", urdf)
        else:  # a path from the scene file's folder, or a packaged arm's name
            urdf_path = resolve("urdf", config.urdf, base)
        if urdf is None and not config.urdf:
            raise SceneError(f"{where}: urdf: required key is missing")
        own = [(base or Path.cwd()) / folder for folder in config.package_dirs]
        for k, folder in enumerate(own):
            if not folder.is_dir():
                raise SceneError(f"{where}: package_dirs[{k}]: {folder} is not a directory")
        self.package_dirs = (*map(Path, package_dirs), *own)
        self.arm: Arm = load_arm(
            urdf_path,
            gravity=config.sim.gravity,
            tip_frame=config.tip_frame,
            package_dirs=self.package_dirs,
        )
        self._fill_effort(where)
        self.obstacles = tuple(_obstacle(o, k, where) for k, o in enumerate(config.obstacles))
        names = [o.name for o in self.obstacles]
        if len(set(names)) != len(names):
            raise SceneError(f"{where}: obstacles: duplicate names in {names}")
        self.goal = np.array(config.goal.position)
        self._check_goal(where)

    def _fill_effort(self, where: str) -> None:
        """Give the joints whose URDF names no torque limit (``effort="0"``) the scene's
        ``sim.max_torque``, in the arm and its Pinocchio model."""
        arm, missing = self.arm, self.arm.effort <= 0.0
        if not missing.any():
            return
        names = [arm.joint_names[k] for k in np.flatnonzero(missing)]
        if self.config.sim.max_torque is None:
            raise SceneError(
                f"{where}: sim.max_torque: required, since the URDF gives joints {names} no "
                "torque limit (effort 0 or no <limit>)"
            )
        arm.effort[missing] = self.config.sim.max_torque
        arm.model.effortLimit[missing] = self.config.sim.max_torque

    def _check_goal(self, where: str) -> None:
        inner, outer = self.arm.reach()
        tol = self.config.goal.tolerance
        r = float(np.linalg.norm(self.goal - self.arm.base_xy))
        if not inner - tol < r < outer + tol:
            raise SceneError(
                f"{where}: goal.position: {self.goal.tolist()} lies outside the arm's "
                f"reachable annulus ({inner:.3f} m to {outer:.3f} m from the base)"
            )
        for k, o in enumerate(self.obstacles):
            if o.contains(self.goal, margin=tol):
                raise SceneError(f"{where}: obstacles[{k}] ('{o.name}') covers the goal")
            if o.contains(self.arm.base_xy, margin=0.0):
                raise SceneError(f"{where}: obstacles[{k}] ('{o.name}') covers the arm's base")

    def checker(self, threads: int = 1) -> CollisionChecker:
        """A new :class:`~armrl.model.collision.CollisionChecker` for this scene."""
        return CollisionChecker(self.arm, self.obstacles, threads=threads)

    @property
    def control_period(self) -> float:
        """Seconds per control step: ``dt * substeps``."""
        return self.config.sim.dt * self.config.sim.substeps

    def __repr__(self) -> str:
        name, arm = self.config.name, self.arm.path.name
        return f"Scene({name!r}, arm={arm}, obstacles={len(self.obstacles)})"


def _obstacle(o: ObstacleConfig, k: int, where: str) -> Obstacle:
    key = f"{where}: obstacles[{k}]"
    if o.kind == "circle":
        if o.radius is None or o.size is not None:
            raise SceneError(f"{key}.radius: a circle needs radius (and no size)")
        return Obstacle(o.name or f"obstacle{k}", "circle", o.center, radius=o.radius)
    if o.size is None or o.radius is not None:
        raise SceneError(f"{key}.size: a box needs size = [width, height] (and no radius)")
    if not math.isfinite(o.angle):
        raise SceneError(f"{key}.angle: must be finite")
    return Obstacle(o.name or f"obstacle{k}", "box", o.center, size=o.size, angle=o.angle)


def scene_from_table(
    table: dict,
    base: Path | None = None,
    path: Path | None = None,
    urdf: str | os.PathLike | None = None,
    package_dirs: Iterable[str | os.PathLike] = (),
) -> Scene:
    """Build a :class:`Scene` from a TOML table (see the module docstring)."""
    where = str(path) if path else "scene"
    try:
        config = from_table(SceneConfig, table, error=SceneError)
    except SceneError as exc:
        raise SceneError(f"{where}: {exc}") from None
    except ConfigError as exc:  # pragma: no cover - from_table raises the requested class
        raise SceneError(f"{where}: {exc}") from None
    return Scene(config, base=base, path=path, urdf=urdf, package_dirs=package_dirs)


def load_scene(
    path: str | os.PathLike | None = None,
    urdf: str | os.PathLike | None = None,
    package_dirs: Iterable[str | os.PathLike] = (),
) -> Scene:
    """Load a scene file, or a packaged scene by name (default: ``"paper"``).

    Parameters
    ----------
    path
        The TOML scene file, or a packaged scene's name (``"paper"``, ``"three_link"``).
    urdf
        Use this URDF (or packaged arm, by name) instead of the one the scene names.
    package_dirs
        Folders searched first for the URDF's ``package://`` packages (``--package-dir``),
        before the scene's ``package_dirs``.

    Raises
    ------
    armrl.SceneError
        For a missing or malformed file, unknown keys or bad values, naming the key.
    armrl.URDFError
        For a bad URDF.
    """
    path = resolve("scenes", path) if path is not None else DEFAULT_SCENE
    if not path.exists() and path.suffix == "":
        raise SceneError(
            f"{path}: file not found, and no packaged scene has that name "
            f"({', '.join(packaged_names('scenes'))})"
        )
    table = read_toml(path, SceneError)
    return scene_from_table(
        table, base=path.parent, path=path, urdf=urdf, package_dirs=package_dirs
    )
