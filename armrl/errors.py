"""Exceptions raised for bad input files and configurations."""

from __future__ import annotations


class URDFError(ValueError):
    """A URDF file that armrl cannot load; the message names the file and the fault."""


class SceneError(ValueError):
    """A scene file that armrl cannot load; the message names the file and the key."""


class ConfigError(ValueError):
    """A configuration value that is missing, unknown or out of range; the message names the key."""


class TrainingError(RuntimeError):
    """Training cannot go on, e.g. the learners' weights are no longer finite."""


class PlanarModelError(ValueError):
    """An arm that armrl's compiled planar model cannot represent exactly (collision
    geometry other than in-plane cylinders); Pinocchio and coal still simulate it."""
