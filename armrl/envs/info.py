"""The ``info`` of the Gymnasium interface, for a batch of lanes at once."""

from __future__ import annotations

from typing import Any

import numpy as np

from armrl.model.scene import Scene
from armrl.sim import BatchSim, StepResult
from armrl.sim.events import COLLISION, EVENT_NAMES, JOINT_LIMIT

_NAMES = np.array(EVENT_NAMES, dtype=object)


def event_hit(scene: Scene, event: int, joint: int, obstacle: int) -> tuple[str | None, str | None]:
    """The name of a step's ``event`` (:data:`armrl.sim.EVENT_NAMES`: ``"goal"``,
    ``"collision"``, ``"joint_limit"``, ``"timeout"``, ``"blowup"``, or None) and what was
    hit: the obstacle's name for a collision, the joint's name for a joint limit, else
    None."""
    if event == COLLISION:
        return EVENT_NAMES[event], scene.obstacles[obstacle].name
    if event == JOINT_LIMIT:
        return EVENT_NAMES[event], scene.arm.joint_names[joint]
    return EVENT_NAMES[event], None


def lane_info(scene: Scene, sim: BatchSim, result: StepResult | None) -> dict[str, Any]:
    """``event``, ``hit`` (:func:`event_hit`), ``end_effector`` and ``steps`` of every
    lane, ``(B,)`` arrays (``(B, 2)`` for the end effector).  With ``result`` None (a
    reset), every event and hit is None."""
    b = sim.batch
    event = np.full(b, None, dtype=object)
    hit = np.full(b, None, dtype=object)
    if result is not None:
        event[:] = _NAMES[result.event]
        for lane in np.flatnonzero((result.event == COLLISION) | (result.event == JOINT_LIMIT)):
            _, hit[lane] = event_hit(
                scene, result.event[lane], result.hit_joint[lane], result.hit_obstacle[lane]
            )  # rare: one lane per trial
    return {
        "event": event,
        "hit": hit,
        "end_effector": sim.tip(),
        "steps": sim.steps.copy(),
    }
