"""Evaluating networks over many states without gradients, in batches, and what their layers read.

The query selectors, the diagnostics and the corrective algorithms' families all run a network over a whole
iteration's states or every label held; they do it here.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.utils import obs_as_tensor
from stable_baselines3.common.vec_env import VecNormalize
from torch import nn

from sb3_icopro.common.policies import DuelingHead
from sb3_icopro.common.replay import observations_at

#: States evaluated per forward pass by the query selectors and the actor-critic diagnostics.
BATCH_SIZE = 256

TensorObservations = th.Tensor | dict[str, th.Tensor]
StateFunction = Callable[[TensorObservations], th.Tensor]


def in_batches(function: StateFunction, observations: TensorObservations, batch_size: int = BATCH_SIZE) -> np.ndarray:
    """``function`` (a per-state tensor) over ``observations`` in batches of ``batch_size``, without gradients.

    :return: the results concatenated along the first axis; ``(0,)`` for no observations
    """
    first = next(iter(observations.values())) if isinstance(observations, dict) else observations
    parts = []
    with th.no_grad():
        for start in range(0, len(first), batch_size):
            batch: TensorObservations
            if isinstance(observations, dict):
                batch = {key: value[start : start + batch_size] for key, value in observations.items()}
            else:
                batch = observations[start : start + batch_size]
            parts.append(function(batch).cpu().numpy())
    return np.concatenate(parts) if parts else np.zeros(0)


def q_values_in_batches(q_function: StateFunction, observations: TensorObservations, batch_size: int = 512) -> np.ndarray:
    """``q_function`` on ``observations`` in batches without gradients, as an (N, n_actions) array."""
    q_values = in_batches(q_function, observations, batch_size)
    return q_values if len(q_values) else np.zeros((0, 0), dtype=np.float32)


def replay_observations(
    buffer: ReplayBuffer,
    positions: np.ndarray,
    env_indices: np.ndarray,
    vec_normalize_env: VecNormalize | None,
    device: th.device,
) -> TensorObservations:
    """The observations stored at (``positions``, ``env_indices``), normalised as in training, on ``device``."""
    observations = observations_at(buffer, positions, env_indices)
    normalized: np.ndarray | dict[str, np.ndarray] = buffer._normalize_obs(observations, vec_normalize_env)
    return obs_as_tensor(normalized, device)


def actor_features(actor: BasePolicy, observations: TensorObservations) -> th.Tensor:
    """An SB3 actor's features of ``observations``: its features extractor, then its hidden layers (SAC's
    ``latent_pi``; TD3's ``mu`` without its last linear layer and tanh), i.e. what its action layer reads.

    :return: (N, features) float tensor
    """
    features = actor.extract_features(observations, actor.features_extractor)
    latent_pi = getattr(actor, "latent_pi", None)
    if isinstance(latent_pi, nn.Module):
        return latent_pi(features)
    mu = getattr(actor, "mu", None)
    if isinstance(mu, nn.Sequential) and len(mu) > 2:
        return mu[:-2](features)
    return features


def q_features(q_net: BasePolicy, observations: TensorObservations) -> th.Tensor:
    """The Q-network's features of ``observations``: its features extractor, then its hidden layers (a dueling
    network's shared trunk), i.e. what its last linear layer reads.

    :param q_net: an SB3 ``QNetwork`` or a :class:`~sb3_icopro.common.policies.DuelingQNetwork`
    :return: (N, features) float tensor
    """
    features = q_net.extract_features(observations, q_net.features_extractor)
    head = getattr(q_net, "q_net", None)
    if isinstance(head, DuelingHead):
        return head.trunk(features)
    if isinstance(head, nn.Sequential) and len(head) > 1:
        return head[:-1](features)
    return features


__all__ = [
    "BATCH_SIZE",
    "StateFunction",
    "TensorObservations",
    "actor_features",
    "in_batches",
    "q_features",
    "q_values_in_batches",
    "replay_observations",
]
