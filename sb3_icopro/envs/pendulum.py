"""Pendulum with a misleading proxy reward: it pays for angular speed, so the proxy's optimum spins the pendulum.

Gymnasium's Pendulum-v1 is the true task: swing the pendulum up and keep it upright with little torque (its reward,
``-(theta^2 + 0.1 theta_dot^2 + 0.001 torque^2)``, is the true reward, between about -16.3 and 0 a step). The proxy
:func:`spin_reward` is what an easy first guess at "swing it up" gives: reward the speed of the pendulum. Speed is
what a swing-up has to build first (energy), so the proxy is right at the start of an episode, and wrong ever after:
its best policy never stops at the top but spins at the maximum speed, the worst of the true reward's terms.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from sb3_icopro.envs.proxy import ProxyRewardWrapper

MAX_SPEED = 8.0  # Pendulum-v1's max_speed, rad/s


def spin_reward(obs: Any, action: Any, true_reward: float, terminated: bool, truncated: bool, info: dict) -> float:
    """The pendulum's angular speed after the step, scaled to [0, 1] (``|theta_dot| / 8``)."""
    return float(abs(obs[2]) / MAX_SPEED)


def make_pendulum_spin_proxy(render_mode: str | None = None) -> gym.Env:
    """Pendulum-v1 (200 steps, torque in [-2, 2]) whose agent sees :func:`spin_reward`; the true reward (Pendulum's
    own) stays in ``info["true_reward"]``.

    :param render_mode: Gymnasium's render mode
    """
    return ProxyRewardWrapper(gym.make("Pendulum-v1", render_mode=render_mode), spin_reward)
