"""CartPole with an uninformative proxy reward: a fast task where only the labels can teach anything."""

from __future__ import annotations

import gymnasium as gym

from sb3_icopro.envs.proxy import ProxyRewardWrapper, zero_reward


def make_cartpole_zero_proxy(render_mode: str | None = None) -> gym.Env:
    """CartPole-v1 whose reward the agent sees is always 0; the true reward (1 a step) stays in ``info``.

    :param render_mode: Gymnasium's render mode
    """
    return ProxyRewardWrapper(gym.make("CartPole-v1", render_mode=render_mode), zero_reward)
