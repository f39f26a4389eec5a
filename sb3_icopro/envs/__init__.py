"""Environments and proxy rewards; importing this module registers the package's Gymnasium ids."""

from sb3_icopro.envs.atari import AtariProxyWrapper, make_atari_env, make_atari_vec_env
from sb3_icopro.envs.cartpole import make_cartpole_zero_proxy
from sb3_icopro.envs.highway import (
    HIGHWAY_REWARDS,
    TRUE_REWARD_PRESET,
    LinearReward,
    make_highway_continuous_env,
    make_highway_env,
)
from sb3_icopro.envs.monitor import PROXY_RETURN_KEY, TrueRewardMonitor, true_reward_monitors
from sb3_icopro.envs.pendulum import make_pendulum_spin_proxy, spin_reward
from sb3_icopro.envs.proxy import (
    PROXY_EPISODE_RETURN_KEY,
    TRUE_EPISODE_RETURN_KEY,
    TRUE_REWARD_KEY,
    ProxyRewardWrapper,
    sign_reward,
    zero_reward,
)
from sb3_icopro.envs.registration import ENV_IDS, register_envs
from sb3_icopro.envs.vec_env import importable_id, make_vec_env

register_envs()

__all__ = [
    "ENV_IDS",
    "HIGHWAY_REWARDS",
    "PROXY_EPISODE_RETURN_KEY",
    "PROXY_RETURN_KEY",
    "TRUE_EPISODE_RETURN_KEY",
    "TRUE_REWARD_KEY",
    "TRUE_REWARD_PRESET",
    "AtariProxyWrapper",
    "LinearReward",
    "ProxyRewardWrapper",
    "TrueRewardMonitor",
    "importable_id",
    "make_atari_env",
    "make_atari_vec_env",
    "make_cartpole_zero_proxy",
    "make_highway_continuous_env",
    "make_highway_env",
    "make_pendulum_spin_proxy",
    "make_vec_env",
    "register_envs",
    "sign_reward",
    "spin_reward",
    "true_reward_monitors",
    "zero_reward",
]
