"""Cutting an iteration's steps into query segments that never cross an episode boundary."""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Literal

import numpy as np

SegmentAlignment = Literal["end", "start"]
SEGMENT_ALIGNMENTS: tuple[SegmentAlignment, ...] = ("end", "start")


@dataclass(frozen=True)
class Segment:
    """Consecutive steps of one env within one episode.

    :param env_index: the env column
    :param positions: (T,) replay-buffer positions, in time order
    """

    env_index: int
    positions: np.ndarray


def cut_segments(
    positions: np.ndarray, episode_ends: np.ndarray, segment_length: int, align: SegmentAlignment = "start"
) -> list[Segment]:
    """Non-overlapping segments of ``segment_length`` steps, each inside one episode.

    Each env's steps are split into pieces at episode ends (a step whose ``done`` is set ends its episode and its
    piece), and each piece is cut into whole segments; the part of a piece shorter than a segment is not queried.

    - ``align="end"``: cut back from each piece's end, so the last steps of every episode (the steps before a crash,
      where a correction matters most) are queryable and the piece's first steps are the ones left out;
    - ``align="start"`` (default): cut from each piece's start, leaving out an episode's last steps.

    The reference code cut the iteration on a fixed grid that ignored episodes, so its segments included episode
    ends but could straddle two episodes; neither alignment here does.

    :param positions: (L,) the iteration's buffer positions in time order
    :param episode_ends: (L, n_envs) whether each step ended its episode (terminated or truncated)
    :param segment_length: T, the steps per segment
    :param align: ``"end"`` or ``"start"``, see above
    :return: the segments, env by env, in time order
    """
    if segment_length < 1:
        raise ValueError(f"segment_length must be >= 1, got {segment_length}")
    if len(positions) != len(episode_ends):
        raise ValueError(f"{len(positions)} positions but {len(episode_ends)} rows of episode ends")
    if align not in SEGMENT_ALIGNMENTS:
        raise ValueError(f"align must be one of {SEGMENT_ALIGNMENTS}, got {align!r}")
    segments = []
    for env_index in range(episode_ends.shape[1]):
        piece_ends = np.flatnonzero(episode_ends[:, env_index]) + 1
        bounds = np.unique(np.concatenate([[0], piece_ends, [len(positions)]]))
        for start, stop in itertools.pairwise(bounds):
            n_segments = (stop - start) // segment_length
            first = start if align == "start" else stop - n_segments * segment_length
            for k in range(n_segments):
                begin = first + k * segment_length
                segments.append(Segment(env_index, positions[begin : begin + segment_length]))
    return segments
