"""One iteration's query round: the segments that can be queried, the queries made of them, the labels they give.

A :class:`QueryRound` reads the replay buffer and the recorder of the newest iteration and writes the labeled
buffer; it needs no algorithm, so it can be built and tested on buffers alone.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.vec_env import VecEnv

from sb3_icopro.common.labeled_buffer import LabelBufferFullError, LabeledBuffer
from sb3_icopro.common.recorder import IterationRecorder, display_action_names
from sb3_icopro.common.replay import observations_at
from sb3_icopro.common.segments import Segment, SegmentAlignment, SegmentCut, cut_segments
from sb3_icopro.labels.types import Correction, Query

ActionReader = Callable[[np.ndarray, int], np.ndarray]


def discrete_actions(buffer: ReplayBuffer) -> ActionReader:
    """A reader of the agent's actions at (positions, env index) of ``buffer``: ``(T,)`` integers, for a Discrete
    action space."""

    def read(positions: np.ndarray, env_index: int) -> np.ndarray:
        return buffer.actions[positions, env_index, 0].astype(np.int64)

    return read


@dataclass
class QueryRound:
    """The newest iteration's segments, the queries built from them, and the labels their answers give.

    :param replay_buffer: the replay buffer, holding the newest iteration's steps just before ``pos``
    :param labeled_buffer: where the labels go
    :param recorder: the infos (and frames) recorded during the iteration
    :param iteration: the iteration's number, stored with its queries and labels
    :param steps_per_env: the newest iteration's steps per env
    :param segment_length: T, steps per query segment
    :param segment_alignment: how an episode's steps are cut into segments (see
        :func:`~sb3_icopro.common.segments.cut_segments`)
    :param segment_cut: whether an episode piece's steps left over from whole segments form a shorter segment
        (``"partial"``) or are not queried (``"whole"``)
    :param stored_actions: (positions, env index) -> the agent's actions there, as a labeler sees them; by default
        :func:`discrete_actions`
    :param env: the env, for the action names a person sees (``None``: no names)
    :param action_space: the env's action space (a Discrete one gives the queries their ``n_actions``)
    """

    replay_buffer: ReplayBuffer
    labeled_buffer: LabeledBuffer
    recorder: IterationRecorder
    iteration: int
    steps_per_env: int
    segment_length: int
    segment_alignment: SegmentAlignment = "start"
    segment_cut: SegmentCut = "partial"
    stored_actions: ActionReader | None = None
    env: VecEnv | None = None
    action_space: spaces.Space | None = None

    def newest_positions(self) -> np.ndarray:
        """Replay-buffer positions of the newest iteration, in time order."""
        buffer = self.replay_buffer
        return (buffer.pos - self.steps_per_env + np.arange(self.steps_per_env)) % buffer.buffer_size

    def candidate_segments(self) -> list[Segment]:
        """The newest iteration's segments that could be queried, env by env, in time order."""
        positions = self.newest_positions()
        ends = self.replay_buffer.dones[positions]
        return cut_segments(positions, ends, self.segment_length, align=self.segment_alignment, cut=self.segment_cut)

    def raw_observations(self, positions: np.ndarray, env_index: int | slice) -> np.ndarray | dict[str, np.ndarray]:
        """The observations stored at ``positions`` of env ``env_index``, before any ``VecNormalize``."""
        return observations_at(self.replay_buffer, positions, env_index)

    def make_queries(self, segments: Sequence[tuple[int, Segment]]) -> list[Query]:
        """Build the queries for (segment index, segment) pairs from the replay buffer and the recorder.

        Their observations are those the replay buffer stores: before a ``VecNormalize``'s normalisation (what a
        labeler and a person understand), which the network gets when the labels are sampled.
        """
        buffer = self.replay_buffer
        read_actions = self.stored_actions or discrete_actions(buffer)
        action_names = display_action_names(self.env) if self.env is not None else None
        n_actions = int(self.action_space.n) if isinstance(self.action_space, spaces.Discrete) else None
        queries = []
        for segment_index, segment in segments:
            positions, env_index = segment.positions, segment.env_index
            queries.append(
                Query(
                    observations=self.raw_observations(positions, env_index),
                    actions=read_actions(positions, env_index),
                    rewards=buffer.rewards[positions, env_index].copy(),
                    infos=self.recorder.infos(positions, env_index),
                    iteration=self.iteration,
                    segment_index=segment_index,
                    buffer_positions=positions.copy(),
                    env_index=env_index,
                    frames=self.recorder.frames(positions, env_index),
                    action_names=action_names,
                    n_actions=n_actions,
                )
            )
        return queries

    def store_corrections(self, queries: Sequence[Query], corrections: Sequence[Correction]) -> int:
        """Put validated answers into the labeled buffer, all or nothing.

        A correction labels the chosen states with the corrective action; "all good" labels every state of the
        segment with the agent's own action; a skipped answer adds nothing.

        :return: the number of labels added
        :raises LabelBufferFullError: when the labels do not fit (then none is added)
        """
        labels = self.labeled_buffer
        dtype = labels.actions.dtype  # type: ignore[attr-defined]
        batches = []
        for query, correction in zip(queries, corrections, strict=True):
            if correction.skipped:
                continue
            if correction.all_good:
                steps = np.arange(len(query))
                label_actions = query.actions.copy()
            else:
                steps = np.array(sorted(correction.actions), dtype=np.int64)
                label_actions = np.array([correction.actions[int(step)] for step in steps], dtype=dtype)
            batches.append((query, correction, steps, label_actions))
        n_new = sum(len(steps) for _, _, steps, _ in batches)
        if len(labels) + n_new > labels.capacity:
            raise LabelBufferFullError(
                f"{n_new} new labels do not fit in the labeled buffer ({len(labels)} of "
                f"{labels.capacity} used); raise labeled_buffer_size"
            )
        for query, correction, steps, label_actions in batches:
            positions = query.buffer_positions[steps]
            labels.add(
                self.raw_observations(positions, query.env_index),
                label_actions,
                agent_actions=query.actions[steps],
                is_correction=np.full(len(steps), not correction.all_good),
                iteration=query.iteration,
                segment=query.segment_index,
                steps=steps,
                env_positions=positions,
                env_index=query.env_index,
            )
        return n_new


__all__ = ["ActionReader", "QueryRound", "discrete_actions"]
