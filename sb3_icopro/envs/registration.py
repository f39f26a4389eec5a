"""Gymnasium ids of the package's tasks, so ``gym.make`` and rl-zoo3 (``--env``) can build them by name.

Atari games keep their own ``<Game>NoFrameskip-v4`` ids (only the benchmark's CPU-sized Pong and Freeway tasks
have ids of their own, for their own zoo entries); their preprocessing and proxy come from
:class:`~sb3_icopro.envs.atari.AtariProxyWrapper` (rl-zoo3's ``env_wrapper``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from sb3_icopro.envs.minatar import minatar_env_ids

ENV_IDS: dict[str, tuple[str, dict[str, Any]]] = {
    "sb3_icopro/CartPoleZeroProxy-v1": ("sb3_icopro.envs.cartpole:make_cartpole_zero_proxy", {}),
    "sb3_icopro/HighwayProxy-v0": ("sb3_icopro.envs.highway:make_highway_env", {"fast": False}),
    "sb3_icopro/HighwayFastProxy-v0": ("sb3_icopro.envs.highway:make_highway_env", {"fast": True}),
    # Continuous actions (Box): for ICoProSAC.
    "sb3_icopro/PendulumSpinProxy-v1": ("sb3_icopro.envs.pendulum:make_pendulum_spin_proxy", {}),
    "sb3_icopro/HighwayContinuousProxy-v0": ("sb3_icopro.envs.highway:make_highway_continuous_env", {}),
    # The benchmark's tasks (sb3_icopro.benchmark.tasks): the same envs under ids of their own, so that zoo_configs/ holds
    # their CPU-sized settings beside the paper-scale entries of the ids above.
    "sb3_icopro/BenchmarkCartPoleZero-v1": ("sb3_icopro.envs.cartpole:make_cartpole_zero_proxy", {}),
    "sb3_icopro/BenchmarkHighwayFast-v0": ("sb3_icopro.envs.highway:make_highway_env", {"fast": True}),
    "sb3_icopro/BenchmarkHighwayFast20k-v0": ("sb3_icopro.envs.highway:make_highway_env", {"fast": True}),
    "sb3_icopro/BenchmarkPong-v4": ("sb3_icopro.envs.atari:make_ale_env", {"game_id": "PongNoFrameskip-v4"}),
    "sb3_icopro/BenchmarkFreeway-v4": ("sb3_icopro.envs.atari:make_ale_env", {"game_id": "FreewayNoFrameskip-v4"}),
    "sb3_icopro/BenchmarkPendulumSpin-v1": ("sb3_icopro.envs.pendulum:make_pendulum_spin_proxy", {}),
    "sb3_icopro/BenchmarkHighwayContinuous-v0": ("sb3_icopro.envs.highway:make_highway_continuous_env", {}),
    # MinAtar's five games (sb3_icopro/MinAtarBreakoutProxy-v1, ...); they take proxy=<name> (default "score").
    **minatar_env_ids(),
}
"""id -> (entry point, default kwargs). The highway ids (continuous one included) take ``proxy=<preset>`` (default
``"lane_change"``), the MinAtar ids ``proxy=<name>`` of :data:`~sb3_icopro.envs.minatar.MINATAR_PROXIES` (default
``"score"``); the benchmark's Atari ids are the game's own env, to be wrapped by ``AtariProxyWrapper`` (their zoo entries'
``env_wrapper``)."""


def register_envs() -> None:
    """Register :data:`ENV_IDS` with Gymnasium (again registering an id is a no-op)."""
    for env_id, (entry_point, kwargs) in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=entry_point, kwargs=kwargs)
