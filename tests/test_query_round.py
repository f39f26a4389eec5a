"""The query round on buffers alone: candidate segments, queries and stored corrections, with no algorithm built."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_icopro.common.corrective import QueryRound
from sb3_icopro.common.labeled_buffer import LabelBufferFullError, LabeledBuffer
from sb3_icopro.common.recorder import IterationRecorder
from sb3_icopro.common.segments import SegmentCut
from sb3_icopro.labelers import Correction

OBSERVATIONS = spaces.Box(-10.0, 10.0, (2,), np.float32)
ACTIONS = spaces.Discrete(3)


def filled_round(
    labeled_capacity: int = 100, steps: int = 20, done_at: int = 13, segment_cut: SegmentCut = "whole"
) -> QueryRound:
    """Two envs, ``steps`` steps each; env 0's episode ends at step ``done_at``. Observation = (step, env)."""
    buffer = ReplayBuffer(50, OBSERVATIONS, ACTIONS, device="cpu", n_envs=2)
    for step in range(steps):
        obs = np.array([[step, 0.0], [step, 1.0]], np.float32)
        dones = np.array([step == done_at, False])
        buffer.add(obs, obs + 1, np.array([[step % 3], [(step + 1) % 3]]), np.array([step, -step]), dones, [{}, {}])
    labels = LabeledBuffer(labeled_capacity, OBSERVATIONS, ACTIONS, device="cpu")
    labels.attach_env_buffer(buffer.buffer_size, buffer.n_envs)
    return QueryRound(
        replay_buffer=buffer,
        labeled_buffer=labels,
        recorder=IterationRecorder(),
        iteration=3,
        steps_per_env=steps,
        segment_length=5,
        segment_cut=segment_cut,
        action_space=ACTIONS,
    )


def test_candidate_segments_stay_within_episodes_env_by_env():
    segments = filled_round().candidate_segments()
    # env 0: the episode of steps 0-13 gives 0-4 and 5-9; the next, 14-19, gives 14-18. env 1: four whole segments.
    assert [(s.env_index, s.positions.tolist()) for s in segments] == [
        (0, [0, 1, 2, 3, 4]),
        (0, [5, 6, 7, 8, 9]),
        (0, [14, 15, 16, 17, 18]),
        (1, [0, 1, 2, 3, 4]),
        (1, [5, 6, 7, 8, 9]),
        (1, [10, 11, 12, 13, 14]),
        (1, [15, 16, 17, 18, 19]),
    ]


def test_partial_cut_also_queries_the_steps_left_over():
    segments = filled_round(segment_cut="partial").candidate_segments()
    # env 0's first episode ends with steps 10-13, four steps; the iteration ends with the fifth step of 14-19.
    assert [(s.env_index, s.positions.tolist()) for s in segments][:4] == [
        (0, [0, 1, 2, 3, 4]),
        (0, [5, 6, 7, 8, 9]),
        (0, [10, 11, 12, 13]),
        (0, [14, 15, 16, 17, 18]),
    ]
    assert segments[4].positions.tolist() == [19]
    query_round = filled_round(segment_cut="partial")
    query = query_round.make_queries([(2, segments[2])])[0]
    assert len(query) == 4
    assert query_round.store_corrections([query], [Correction()]) == 4


def test_queries_carry_the_stored_steps():
    query_round = filled_round()
    segments = query_round.candidate_segments()
    query = query_round.make_queries([(4, segments[4])])[0]
    np.testing.assert_array_equal(query.observations[:, 0], [5, 6, 7, 8, 9])
    np.testing.assert_array_equal(query.observations[:, 1], np.ones(5))
    np.testing.assert_array_equal(query.actions, [(step + 1) % 3 for step in range(5, 10)])
    np.testing.assert_array_equal(query.rewards, [-5, -6, -7, -8, -9])
    assert (query.iteration, query.segment_index, query.env_index, query.n_actions) == (3, 4, 1, 3)
    np.testing.assert_array_equal(query.buffer_positions, [5, 6, 7, 8, 9])


def test_corrections_become_labels_linked_to_their_transitions():
    query_round = filled_round()
    segments = query_round.candidate_segments()
    queries = query_round.make_queries([(0, segments[0]), (3, segments[3]), (5, segments[5])])
    added = query_round.store_corrections(queries, [Correction({1: 2}), Correction(), Correction(skipped=True)])
    labels = query_round.labeled_buffer
    assert added == 1 + 5 == len(labels)
    assert labels.n_corrections == 1
    # (1, env 0): the correction; (1, env 1): "all good", the agent's action; (12, env 1): skipped, no label
    np.testing.assert_array_equal(labels.label_actions_at(np.array([1, 1, 12]), np.array([0, 1, 1])), [2, 2, -1])


def test_labels_that_do_not_fit_are_all_refused():
    query_round = filled_round(labeled_capacity=4)
    segments = query_round.candidate_segments()
    queries = query_round.make_queries([(0, segments[0])])
    with pytest.raises(LabelBufferFullError):
        query_round.store_corrections(queries, [Correction()])
    assert len(query_round.labeled_buffer) == 0
