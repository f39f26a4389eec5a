"""Proxy rewards: the agent sees a misspecified reward while the true one is kept in ``info``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

TRUE_REWARD_KEY = "true_reward"
TRUE_EPISODE_RETURN_KEY = "true_episode_return"
PROXY_EPISODE_RETURN_KEY = "proxy_episode_return"

ProxyFn = Callable[[Any, Any, float, bool, bool, dict[str, Any]], float]


class ProxyRewardWrapper(gym.Wrapper):
    """Replace the reward by ``proxy(obs, action, true_reward, terminated, truncated, info)``.

    The wrapped env's own reward is the true reward. Every step puts it in ``info["true_reward"]``; the step that
    ends an episode also puts the episode's true return in ``info["true_episode_return"]`` and its proxy return in
    ``info["proxy_episode_return"]`` (read by :class:`~sb3_icopro.callbacks.TrueRewardLoggerCallback`). An episode
    is what this wrapper sees between resets: put it below wrappers that end episodes early (Atari's life loss) to
    report whole games.

    :param env: the environment, whose own reward is the true reward
    :param proxy: the proxy reward function; it may read ``info`` (e.g. reward features the env put there)
    """

    def __init__(self, env: gym.Env, proxy: ProxyFn) -> None:
        super().__init__(env)
        self.proxy = proxy
        self._true_return = 0.0
        self._proxy_return = 0.0

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self._true_return = 0.0
        self._proxy_return = 0.0
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        true_reward = float(reward)
        info[TRUE_REWARD_KEY] = true_reward
        proxy_reward = float(self.proxy(obs, action, true_reward, terminated, truncated, info))
        self._true_return += true_reward
        self._proxy_return += proxy_reward
        if terminated or truncated:
            info[TRUE_EPISODE_RETURN_KEY] = self._true_return
            info[PROXY_EPISODE_RETURN_KEY] = self._proxy_return
        return obs, proxy_reward, terminated, truncated, info


class ZeroProxyWrapper(ProxyRewardWrapper):
    """:class:`ProxyRewardWrapper` with :func:`zero_reward`: the env's own reward goes to ``info`` as the true reward,
    the agent gets 0 (for rl-zoo3's ``env_wrapper``, which passes the env alone).

    :param env: the environment, whose own reward is the true reward
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env, zero_reward)


def zero_reward(*_: Any) -> float:
    """An uninformative proxy: always 0."""
    return 0.0


def sign_reward(obs: Any, action: Any, true_reward: float, *_: Any) -> float:
    """The sign of the true reward, in {-1, 0, 1} (the Atari proxy: SB3's ``ClipRewardEnv``)."""
    return float(np.sign(true_reward))
