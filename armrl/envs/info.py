"""The ``info`` of the Gymnasium interface, for a batch of lanes at once."""

from __future__ import annotations

from typing import Any

import numpy as np

from armrl.model.scene import Scene
from armrl.sim import BatchSim, StepResult
from armrl.sim.events import COLLISION, EVENT_NAMES, JOINT_LIMIT

_NAMES = np.array(EVENT_NAMES, dtype=object)


def lane_info(scene: Scene, sim: BatchSim, result: StepResult | None) -> dict[str, Any]:
    """``event``, ``hit``, ``end_effector`` and ``steps`` of every lane, ``(B,)`` arrays
    (``(B, 2)`` for the end effector).

    ``event`` is the name of the step's event (:data:`armrl.sim.EVENT_NAMES`: ``"goal"``,
    ``"collision"``, ``"joint_limit"``, ``"timeout"``, ``"blowup"``) or None; ``hit`` the
    obstacle's name for a collision, the joint's name for a joint limit, else None.  With
    ``result`` None (a reset), every event and hit is None.
    """
    b = sim.batch
    event = np.full(b, None, dtype=object)
    hit = np.full(b, None, dtype=object)
    if result is not None:
        event[:] = _NAMES[result.event]
        for lane in np.flatnonzero(result.event == COLLISION):  # rare: one lane per trial
            hit[lane] = scene.obstacles[result.hit_obstacle[lane]].name
        for lane in np.flatnonzero(result.event == JOINT_LIMIT):
            hit[lane] = scene.arm.joint_names[result.hit_joint[lane]]
    return {
        "event": event,
        "hit": hit,
        "end_effector": sim.tip(),
        "steps": sim.steps.copy(),
    }
