"""Gymnasium environments on the batched simulator: :class:`ArmEnv`, registered as
``armrl/TwoLinkReach-v0``, and :class:`ArmVectorEnv`, its vector entry point
(``gymnasium.make_vec``); :mod:`armrl.envs.spaces` declares their normalised actions."""

from armrl.envs.arm_env import ArmEnv
from armrl.envs.vector_env import ArmVectorEnv

__all__ = ["ArmEnv", "ArmVectorEnv"]
