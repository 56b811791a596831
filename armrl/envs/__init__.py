"""Gymnasium environments on the batched simulator: :class:`ArmEnv`, registered as
``armrl/TwoLinkReach-v0``."""

from armrl.envs.arm_env import ArmEnv

__all__ = ["ArmEnv"]
