"""Cutting an iteration's steps into query segments that never cross an episode boundary."""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Literal

import numpy as np

SegmentAlignment = Literal["end", "start"]
SEGMENT_ALIGNMENTS: tuple[SegmentAlignment, ...] = ("end", "start")
SegmentCut = Literal["partial", "whole"]
SEGMENT_CUTS: tuple[SegmentCut, ...] = ("partial", "whole")


@dataclass(frozen=True)
class Segment:
    """Consecutive steps of one env within one episode.

    :param env_index: the env column
    :param positions: (T,) replay-buffer positions, in time order; fewer than ``segment_length`` where the episode
        piece it comes from was shorter (``cut="partial"``)
    """

    env_index: int
    positions: np.ndarray


def cut_segments(
    positions: np.ndarray,
    episode_ends: np.ndarray,
    segment_length: int,
    align: SegmentAlignment = "start",
    cut: SegmentCut = "partial",
) -> list[Segment]:
    """Non-overlapping segments of at most ``segment_length`` steps, each inside one episode.

    Each env's steps are split into pieces at episode ends (a step whose ``done`` is set ends its episode and its
    piece), and each piece is cut into whole segments of ``segment_length`` steps:

    - ``align="start"`` (default): cut from each piece's start, so the piece's last ``len % segment_length`` steps
      are its remainder;
    - ``align="end"``: cut back from each piece's end, so the last steps of every episode (the steps before a crash,
      where a correction matters most) fall in whole segments and the piece's first steps are its remainder.

    ``cut`` says what becomes of the remainder:

    - ``"partial"`` (default): it is one shorter segment, so every step can be queried, and an episode shorter
      than a segment (a new agent's 6-10-step Breakout games) is one segment of its own;
    - ``"whole"``: it is not queried (the behaviour before issue 29): a task whose early episodes are all shorter
      than a segment then has nothing to ask.

    The reference code cut the iteration on a fixed grid that ignored episodes, so its segments included episode
    ends but could straddle two episodes (docs/icopro.md's known faults); no option here does.

    :param positions: (L,) the iteration's buffer positions in time order
    :param episode_ends: (L, n_envs) whether each step ended its episode (terminated or truncated)
    :param segment_length: T, the most steps per segment
    :param align: ``"start"`` or ``"end"``, see above
    :param cut: ``"partial"`` or ``"whole"``, see above
    :return: the segments, env by env, in time order
    """
    if segment_length < 1:
        raise ValueError(f"segment_length must be >= 1, got {segment_length}")
    if len(positions) != len(episode_ends):
        raise ValueError(f"{len(positions)} positions but {len(episode_ends)} rows of episode ends")
    if align not in SEGMENT_ALIGNMENTS:
        raise ValueError(f"align must be one of {SEGMENT_ALIGNMENTS}, got {align!r}")
    if cut not in SEGMENT_CUTS:
        raise ValueError(f"cut must be one of {SEGMENT_CUTS}, got {cut!r}")
    segments: list[Segment] = []
    for env_index in range(episode_ends.shape[1]):
        piece_ends = np.flatnonzero(episode_ends[:, env_index]) + 1
        bounds = np.unique(np.concatenate([[0], piece_ends, [len(positions)]]))
        for start, stop in itertools.pairwise(bounds):
            n_whole, remainder = divmod(stop - start, segment_length)
            first = start if align == "start" else start + remainder
            cuts = [(first + k * segment_length, first + (k + 1) * segment_length) for k in range(n_whole)]
            if cut == "partial" and remainder and align == "start":
                cuts.append((stop - remainder, stop))
            elif cut == "partial" and remainder:
                cuts.insert(0, (start, first))
            segments.extend(Segment(env_index, positions[begin:end]) for begin, end in cuts)
    return segments
