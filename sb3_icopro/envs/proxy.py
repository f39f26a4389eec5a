"""Proxy rewards: the agent sees a misspecified reward while the true one is kept in ``info``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, SupportsFloat

import gymnasium as gym

TRUE_REWARD_KEY = "true_reward"
TRUE_EPISODE_RETURN_KEY = "true_episode_return"

ProxyFn = Callable[[Any, Any, float, bool, bool, dict[str, Any]], float]


class ProxyRewardWrapper(gym.Wrapper):
    """Replace the reward by ``proxy(obs, action, true_reward, terminated, truncated, info)``.

    The true reward goes to ``info["true_reward"]``, and at the end of an episode its return to
    ``info["true_episode_return"]``.

    :param env: the environment, whose own reward is the true reward
    :param proxy: the proxy reward function
    """

    def __init__(self, env: gym.Env, proxy: ProxyFn) -> None:
        super().__init__(env)
        self.proxy = proxy
        self._true_return = 0.0

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self._true_return = 0.0
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        true_reward = float(reward)
        self._true_return += true_reward
        info[TRUE_REWARD_KEY] = true_reward
        if terminated or truncated:
            info[TRUE_EPISODE_RETURN_KEY] = self._true_return
        proxy_reward = self.proxy(obs, action, true_reward, terminated, truncated, info)
        return obs, proxy_reward, terminated, truncated, info


def zero_reward(*_: Any) -> float:
    """An uninformative proxy: always 0."""
    return 0.0
