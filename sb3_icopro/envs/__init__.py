"""Environments and proxy rewards."""

from sb3_icopro.envs.proxy import TRUE_EPISODE_RETURN_KEY, TRUE_REWARD_KEY, ProxyRewardWrapper, zero_reward

__all__ = ["TRUE_EPISODE_RETURN_KEY", "TRUE_REWARD_KEY", "ProxyRewardWrapper", "zero_reward"]
