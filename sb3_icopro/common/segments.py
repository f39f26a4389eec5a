"""Cutting an iteration's steps into query segments that never cross an episode boundary."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Segment:
    """Consecutive steps of one env within one episode.

    :param env_index: the env column
    :param positions: (T,) replay-buffer positions, in time order
    """

    env_index: int
    positions: np.ndarray


def cut_segments(positions: np.ndarray, episode_ends: np.ndarray, segment_length: int) -> list[Segment]:
    """Non-overlapping segments of ``segment_length`` steps, each inside one episode.

    Each env's steps are split at episode ends (a step whose ``done`` is set ends its episode and may close a
    segment), and each piece is cut from its start into whole segments; a shorter remainder is not queried.

    :param positions: (L,) the iteration's buffer positions in time order
    :param episode_ends: (L, n_envs) whether each step ended its episode (terminated or truncated)
    :param segment_length: T, the steps per segment
    :return: the segments, env by env, in time order
    """
    if segment_length < 1:
        raise ValueError(f"segment_length must be >= 1, got {segment_length}")
    if len(positions) != len(episode_ends):
        raise ValueError(f"{len(positions)} positions but {len(episode_ends)} rows of episode ends")
    segments = []
    for env_index in range(episode_ends.shape[1]):
        start = 0
        for step in range(len(positions)):
            closes_episode = bool(episode_ends[step, env_index])
            if step + 1 - start == segment_length:
                segments.append(Segment(env_index, positions[start : step + 1]))
                start = step + 1
            elif closes_episode:
                start = step + 1
    return segments
