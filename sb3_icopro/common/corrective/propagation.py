"""The propagation phase's minibatches: shuffled passes over the transitions of the most recent iterations."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from sb3_icopro.common.replay import transitions_at


@dataclass
class PropagationBatch:
    """One propagation minibatch: SB3's 1-step samples and where they are in the replay buffer.

    :param samples: the 1-step transitions
    :param positions: (N,) their replay-buffer positions
    :param env_indices: (N,) their env columns
    """

    samples: ReplayBufferSamples
    positions: np.ndarray
    env_indices: np.ndarray

    def n_step_samples(self, model: OffPolicyAlgorithm) -> ReplayBufferSamples:
        """The n-step view of the same transitions (the model's replay buffer must be an NStepReplayBuffer)."""
        assert model.replay_buffer is not None
        return transitions_at(model.replay_buffer, self.positions, self.env_indices, model._vec_normalize_env, n_step=True)


def recent_transitions(buffer: ReplayBuffer, steps_per_env: int) -> tuple[np.ndarray, np.ndarray]:
    """(positions, env indices) of every transition of the last ``steps_per_env`` steps of each env (fewer while the
    buffer holds fewer), oldest first, env by env within a step.

    :param buffer: the replay buffer
    :param steps_per_env: how many of each env's most recent steps
    """
    stored = buffer.buffer_size if buffer.full else buffer.pos
    # The slot at `pos` is the oldest once the buffer is full, and not a valid transition with optimize_memory.
    count = min(steps_per_env, stored, buffer.buffer_size - 1)
    positions = (buffer.pos - count + np.arange(count)) % buffer.buffer_size
    return np.repeat(positions, buffer.n_envs), np.tile(np.arange(buffer.n_envs), count)


def index_batches(n_transitions: int, batch_size: int, gradient_steps: int) -> list[np.ndarray]:
    """Index batches into ``n_transitions``: one shuffled pass (``gradient_steps=-1``), or ``gradient_steps``
    batches drawn from as many shuffled passes as they need."""
    n_batches = -(-n_transitions // batch_size) if gradient_steps == -1 else gradient_steps
    n_passes = -(-n_batches * batch_size // n_transitions)
    order = np.concatenate([np.random.permutation(n_transitions) for _ in range(n_passes)])
    return [order[i * batch_size : (i + 1) * batch_size] for i in range(n_batches)]


def propagation_minibatches(
    buffer: ReplayBuffer,
    steps_per_env: int,
    batch_size: int,
    gradient_steps: int,
    vec_normalize_env: VecNormalize | None = None,
) -> Iterator[PropagationBatch]:
    """The minibatches over the transitions of each env's last ``steps_per_env`` steps, read from ``buffer`` one by
    one (each batch env by env, as :func:`~sb3_icopro.common.replay.transitions_at` reads them).

    :param buffer: the replay buffer
    :param steps_per_env: how many of each env's most recent steps the phase covers
    :param batch_size: transitions per minibatch
    :param gradient_steps: -1 for one shuffled pass, else the number of minibatches
    :param vec_normalize_env: the VecNormalize wrapper whose statistics the networks see, if any
    """
    positions, env_indices = recent_transitions(buffer, steps_per_env)
    for batch in index_batches(len(positions), batch_size, gradient_steps):
        batch = batch[np.argsort(env_indices[batch], kind="stable")]
        batch_positions, batch_envs = positions[batch], env_indices[batch]
        samples = transitions_at(buffer, batch_positions, batch_envs, vec_normalize_env)
        yield PropagationBatch(samples, batch_positions, batch_envs)


__all__ = ["PropagationBatch", "index_batches", "propagation_minibatches", "recent_transitions"]
