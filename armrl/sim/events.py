"""How a control step can end a trial (section 3), and what a step of the batch returns."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NONE, GOAL, COLLISION, JOINT_LIMIT, TIMEOUT, BLOWUP = range(6)
EVENT_NAMES = (None, "goal", "collision", "joint_limit", "timeout", "blowup")
MODES = ("torque", "position")


@dataclass
class StepResult:
    """What one control step of the batch produced; every array is ``(B,)``.

    Attributes
    ----------
    reward
        The reinforcement of section 3.
    event
        One of the event codes ``NONE, GOAL, COLLISION, JOINT_LIMIT, TIMEOUT, BLOWUP``.
    terminated
        The trial ended at the destination, in a collision or in a blow-up.
    truncated
        The trial reached ``sim.max_steps`` without ending.
    hit_joint
        Index of the joint whose link hit an obstacle or whose limit was hit (-1 otherwise).
    hit_obstacle
        Index of the obstacle hit (-1 otherwise).
    """

    reward: np.ndarray
    event: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    hit_joint: np.ndarray
    hit_obstacle: np.ndarray
