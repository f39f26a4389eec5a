"""Vectorised envs of the package's ids that subprocesses can build, whatever their start method.

Gymnasium 1.x finds an id only in a process that has registered it. A :class:`SubprocVecEnv` worker started with
``spawn`` or ``forkserver`` (SB3's default) imports nothing of its parent's ``__main__``, so
``gym.make("sb3_icopro/CartPoleZeroProxy-v1")`` there raises ``NamespaceNotFound``. Gymnasium's answer is the
``module:env_id`` form: ``gym.make("sb3_icopro.envs:sb3_icopro/CartPoleZeroProxy-v1")`` imports ``sb3_icopro.envs``
(which registers the ids) in whichever process makes the env.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from stable_baselines3.common import env_util
from stable_baselines3.common.vec_env import VecEnv

from sb3_icopro.envs.registration import ENV_IDS

REGISTERING_MODULE = "sb3_icopro.envs"
"""The module whose import registers :data:`~sb3_icopro.envs.registration.ENV_IDS`."""


def importable_id(env_id: str) -> str:
    """``env_id`` in Gymnasium's ``module:env_id`` form when it is one of the package's ids (else unchanged), so
    that ``gym.make`` in any process (a subprocess worker included) finds it.

    :param env_id: a Gymnasium id, e.g. ``"sb3_icopro/CartPoleZeroProxy-v1"``
    :return: e.g. ``"sb3_icopro.envs:sb3_icopro/CartPoleZeroProxy-v1"``
    """
    return f"{REGISTERING_MODULE}:{env_id}" if env_id in ENV_IDS else env_id


def make_vec_env(env_id: str | type[gym.Env] | Any, n_envs: int = 1, **kwargs: Any) -> VecEnv:
    """SB3's :func:`~stable_baselines3.common.env_util.make_vec_env`, with the package's ids given in the form
    :func:`importable_id` makes, so that ``vec_env_cls=SubprocVecEnv`` works with every start method.

    :param env_id: a Gymnasium id, an env class or a callable that returns an env (the last two as SB3 takes them)
    :param n_envs: how many envs
    :param kwargs: SB3's other ``make_vec_env`` arguments (``seed``, ``vec_env_cls``, ``vec_env_kwargs``, ...)
    """
    env_id = importable_id(env_id) if isinstance(env_id, str) else env_id
    return env_util.make_vec_env(env_id, n_envs=n_envs, **kwargs)
