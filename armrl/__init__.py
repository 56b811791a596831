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
    "PlanarModelError",
    "Scene",
    "SceneError",
    "URDFError",
    "load_arm",
    "load_scene",
]

if "armrl/TwoLinkReach-v0" not in gym.registry:
    gym.register(
        id="armrl/TwoLinkReach-v0",
        entry_point="armrl.envs.arm_env:ArmEnv",
        vector_entry_point="armrl.envs.vector_env:ArmVectorEnv",
    )
