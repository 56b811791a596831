"""armrl: reinforcement learning for planar manipulator obstacle avoidance and control.

A reproduction of Tham & Prager (1993) on a real robotics stack: URDF arms
loaded by Pinocchio, FCL collision checks, a batched simulator and a
Gymnasium environment.
"""

from __future__ import annotations

import gymnasium as gym

from armrl.envs import ArmEnv, ArmVectorEnv
from armrl.errors import ConfigError, PlanarModelError, SceneError, URDFError
from armrl.model.arm import Arm, load_arm
from armrl.model.scene import Scene, load_scene

__version__ = "0.1.0"
__all__ = [
    "Arm",
    "ArmEnv",
    "ArmVectorEnv",
    "ConfigError",
    "ENV_IDS",
    "PlanarModelError",
    "Scene",
    "SceneError",
    "URDFError",
    "load_arm",
    "load_scene",
]

# Gymnasium ids of the packaged scenes (``gymnasium.make(id)`` / ``make_vec``); any other
# scene or URDF is ``scene=...`` to any of them
ENV_IDS = {
    "armrl/TwoLinkReach-v0": "paper",
    "armrl/TwoLinkVerticalReach-v0": "vertical",
    "armrl/ThreeLinkReach-v0": "three_link",
    "armrl/FourLinkReach-v0": "four_link",
    "armrl/FiveLinkReach-v0": "five_link",
}
for _id, _scene in ENV_IDS.items():
    if _id not in gym.registry:
        gym.register(
            id=_id,
            entry_point="armrl.envs.arm_env:ArmEnv",
            vector_entry_point="armrl.envs.vector_env:ArmVectorEnv",
            kwargs={"scene": _scene},
        )
del _id, _scene
