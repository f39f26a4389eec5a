"""Environments and proxy rewards; importing this module registers the package's Gymnasium ids."""

from sb3_icopro.envs.proxy import (
    PROXY_EPISODE_RETURN_KEY,
    TRUE_EPISODE_RETURN_KEY,
    TRUE_REWARD_KEY,
    ProxyRewardWrapper,
    sign_reward,
    zero_reward,
)
from sb3_icopro.envs.registration import ENV_IDS, register_envs

register_envs()

__all__ = [
    "ENV_IDS",
    "PROXY_EPISODE_RETURN_KEY",
    "TRUE_EPISODE_RETURN_KEY",
    "TRUE_REWARD_KEY",
    "ProxyRewardWrapper",
    "register_envs",
    "sign_reward",
    "zero_reward",
]
