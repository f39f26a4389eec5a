"""Gymnasium ids of the package's tasks, so ``gym.make`` and rl-zoo3 (``--env``) can build them by name.

Atari games keep their own ``<Game>NoFrameskip-v4`` ids; their preprocessing and proxy come from
:class:`~sb3_icopro.envs.atari.AtariProxyWrapper` (rl-zoo3's ``env_wrapper``).
"""

from __future__ import annotations

import gymnasium as gym

ENV_IDS = {
    "sb3_icopro/CartPoleZeroProxy-v1": ("sb3_icopro.envs.cartpole:make_cartpole_zero_proxy", {}),
    "sb3_icopro/HighwayProxy-v0": ("sb3_icopro.envs.highway:make_highway_env", {"fast": False}),
    "sb3_icopro/HighwayFastProxy-v0": ("sb3_icopro.envs.highway:make_highway_env", {"fast": True}),
}
"""id -> (entry point, default kwargs). The highway ids take ``proxy=<preset>`` (default ``"lane_change"``)."""


def register_envs() -> None:
    """Register :data:`ENV_IDS` with Gymnasium (again registering an id is a no-op)."""
    for env_id, (entry_point, kwargs) in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=entry_point, kwargs=kwargs)
