"""Reading given transitions out of SB3's replay buffers (and :class:`~sb3_icopro.common.frame_buffer.FrameStackReplayBuffer`).

SB3 samples random (position, env) pairs; ICoPro's propagation phase instead makes shuffled passes over chosen
transitions and needs the 1-step and the n-step view of the *same* transitions. SB3's ``_get_samples`` picks the
env column at random, so we hand it a one-env view of the buffer (numpy views, no copy): with a single env column
the choice is forced and SB3's own code (including the n-step return of ``NStepReplayBuffer``) does the rest.

Stored observations are read through :func:`observations_at`, never from the arrays directly: a frame buffer's
``observations`` are rebuilt from frames when indexed, and slicing them gives a view, as with SB3's arrays.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.type_aliases import DictReplayBufferSamples, ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

_PER_ENV_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def one_env_view(buffer: ReplayBuffer, env_index: int) -> ReplayBuffer:
    """A shallow copy of ``buffer`` whose arrays are views of env column ``env_index`` only."""
    if buffer.n_envs == 1:
        return buffer
    view = copy.copy(buffer)
    view.n_envs = 1
    for name in _PER_ENV_ARRAYS:
        array = getattr(buffer, name, None)
        if isinstance(array, dict):
            setattr(view, name, {key: value[:, env_index : env_index + 1] for key, value in array.items()})
        elif array is not None:
            setattr(view, name, array[:, env_index : env_index + 1])
    return view


def observations_at(
    buffer: ReplayBuffer, positions: np.ndarray, env_indices: np.ndarray | int | slice
) -> np.ndarray | dict[str, np.ndarray]:
    """Copies of the observations stored at (``positions``, ``env_indices``), from any of SB3's buffers or a frame buffer.

    :param buffer: the replay buffer
    :param positions: (N,) buffer positions
    :param env_indices: (N,) env columns, one env column for all, or ``slice(None)`` for every env (then the
        result has an env axis after the positions axis)
    :return: ``(N, *obs_shape)`` observations, ``(N, n_envs, *obs_shape)`` for ``slice(None)``, or a dict of them
    """
    positions = np.asarray(positions)
    if positions.ndim != 1:
        raise ValueError(f"positions must be a 1-d array, got shape {positions.shape}")
    # An index array on the first axis makes numpy copy, and a frame buffer rebuilds: the rows are always new arrays.
    observations: Any = buffer.observations
    if isinstance(observations, dict):
        return {key: value[positions, env_indices] for key, value in observations.items()}
    return observations[positions, env_indices]


def _concatenate(parts: list[ReplayBufferSamples]) -> ReplayBufferSamples:
    if len(parts) == 1:
        return parts[0]
    fields: list[Any] = []
    for values in zip(*parts, strict=True):
        if values[0] is None:
            fields.append(None)
        elif isinstance(values[0], dict):
            fields.append({key: th.cat([value[key] for value in values]) for key in values[0]})
        else:
            fields.append(th.cat(values))
    return type(parts[0])(*fields)  # type: ignore[arg-type]


def transitions_at(
    buffer: ReplayBuffer,
    positions: np.ndarray,
    env_indices: np.ndarray,
    env: VecNormalize | None = None,
    n_step: bool = False,
) -> ReplayBufferSamples:
    """The transitions at (``positions``, ``env_indices``), in that order.

    :param buffer: an SB3 replay buffer (plain, n-step or Dict)
    :param positions: (N,) buffer positions
    :param env_indices: (N,) env columns, sorted ascending (so the per-env parts concatenate in order)
    :param env: VecNormalize wrapper to normalise with, as in SB3's sampling
    :param n_step: the n-step return of an ``NStepReplayBuffer`` instead of the 1-step transition
    """
    if np.any(np.diff(env_indices) < 0):
        raise ValueError("env_indices must be sorted ascending")
    one_step = DictReplayBuffer._get_samples if isinstance(buffer, DictReplayBuffer) else ReplayBuffer._get_samples
    parts = []
    for env_index in np.unique(env_indices):
        view = one_env_view(buffer, int(env_index))
        chosen = positions[env_indices == env_index]
        parts.append(view._get_samples(chosen, env) if n_step else one_step(view, chosen, env))  # type: ignore[arg-type]
    return _concatenate(parts)  # type: ignore[arg-type]


__all__ = ["DictReplayBufferSamples", "observations_at", "one_env_view", "transitions_at"]
