"""The batched simulator: ``B`` independent arms of one scene stepped together.

- :mod:`armrl.sim.events`: the event codes of section 3 and :class:`StepResult`;
- :mod:`armrl.sim.laws`: the task's laws, written once (Eq. 7, the section-3 events and
  reward, the tip position);
- :mod:`armrl.sim.planar`: the planar model of an arm, extracted from Pinocchio's;
- :mod:`armrl.sim.kernels` and :mod:`armrl.sim.step`: its compiled dynamics, contacts
  and control step (the fast ``numba`` backend);
- :mod:`armrl.sim.batch`: :class:`BatchSim`, with Pinocchio and coal as the reference;
- :mod:`armrl.sim.starts`: random collision-free starts, per lane.
"""

from armrl.sim.batch import BACKENDS, BatchSim, reward
from armrl.sim.events import (
    BLOWUP,
    COLLISION,
    EVENT_NAMES,
    GOAL,
    JOINT_LIMIT,
    MODES,
    NONE,
    TIMEOUT,
    StepResult,
)
from armrl.sim.starts import SCREEN_BAND, StartSampler, sample_starts

__all__ = [
    "BACKENDS",
    "BLOWUP",
    "COLLISION",
    "EVENT_NAMES",
    "GOAL",
    "JOINT_LIMIT",
    "MODES",
    "NONE",
    "SCREEN_BAND",
    "TIMEOUT",
    "BatchSim",
    "StartSampler",
    "StepResult",
    "reward",
    "sample_starts",
]
