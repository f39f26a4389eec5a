import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from sb3_icopro.common.segments import cut_segments


def test_segments_split_at_episode_ends():
    positions = np.arange(10, 22) % 16  # wraps around the buffer end
    ends = np.zeros((12, 1), dtype=bool)
    ends[4, 0] = True  # the first episode ends at position 14: [13, 14] and the final [5] are too short
    # The first episode ends at position 14 (step 4); the iteration ends at position 5, mid-episode.
    segments = cut_segments(positions, ends, 3, align="start", cut="whole")
    assert [s.positions.tolist() for s in segments] == [[10, 11, 12], [15, 0, 1], [2, 3, 4]]
    # Cut back from the ends: the steps that end an episode (and the iteration) are queryable.
    segments = cut_segments(positions, ends, 3, align="end", cut="whole")
    assert [s.positions.tolist() for s in segments] == [[12, 13, 14], [0, 1, 2], [3, 4, 5]]


def test_segments_end_alignment_covers_every_episode_end():
    # highway-fast training episodes mostly crash after 11-13 steps: with 10-step segments cut from each episode's
    # start, the crash step is queryable only in episodes whose length is a multiple of 10.
    lengths = [12, 11, 13, 12, 30, 7]
    ends = np.zeros((sum(lengths), 1), dtype=bool)
    episode_ends = np.cumsum(lengths) - 1  # 11, 22, 35, 47, 77, 84
    ends[episode_ends, 0] = True
    positions = np.arange(len(ends))
    queried = {
        align: {int(p) for s in cut_segments(positions, ends, 10, align=align, cut="whole") for p in s.positions}
        for align in ("end", "start")
    }
    assert {int(e) for e in episode_ends if e in queried["end"]} == {11, 22, 35, 47, 77}  # all but the 7-step one
    assert {int(e) for e in episode_ends if e in queried["start"]} == {77}


def test_segments_reject_an_unknown_alignment():
    with pytest.raises(ValueError, match="align must be one of"):
        cut_segments(np.arange(4), np.zeros((4, 1), dtype=bool), 2, align="middle")  # type: ignore[arg-type]


@settings(max_examples=200, deadline=None)
@given(
    ends=arrays(bool, st.tuples(st.integers(1, 60), st.integers(1, 3))),
    length=st.integers(1, 12),
    align=st.sampled_from(["end", "start"]),
)
def test_whole_segments_never_cross_episodes_nor_overlap(ends, length, align):
    positions = np.arange(len(ends))
    segments = cut_segments(positions, ends, length, align=align, cut="whole")
    used = set()
    for segment in segments:
        assert len(segment.positions) == length
        assert np.all(np.diff(segment.positions) == 1)
        # Only the last step of a segment may end an episode.
        assert not ends[segment.positions[:-1], segment.env_index].any()
        keys = {(segment.env_index, int(p)) for p in segment.positions}
        assert not keys & used
        used |= keys
    # Every whole run of `length` steps inside an episode piece is found: count them independently.
    expected = 0
    for env in range(ends.shape[1]):
        run = 0
        for step in range(len(ends)):
            run += 1
            if run == length:
                expected, run = expected + 1, 0
            elif ends[step, env]:
                run = 0
    assert len(segments) == expected
    if align == "end":
        # Every episode end whose episode piece holds a whole segment closes a segment.
        closing = {(s.env_index, int(s.positions[-1])) for s in segments}
        for env in range(ends.shape[1]):
            previous_end = -1
            for step in np.flatnonzero(ends[:, env]):
                if step - previous_end >= length:
                    assert (env, int(step)) in closing
                previous_end = step


@settings(max_examples=200, deadline=None)
@given(
    ends=arrays(bool, st.tuples(st.integers(1, 60), st.integers(1, 3))),
    length=st.integers(1, 12),
    align=st.sampled_from(["end", "start"]),
)
def test_partial_segments_cover_every_step_once_within_episodes(ends, length, align):
    positions = np.arange(len(ends))
    segments = cut_segments(positions, ends, length, align=align, cut="partial")
    whole = cut_segments(positions, ends, length, align=align, cut="whole")
    covered = []
    for segment in segments:
        assert 1 <= len(segment.positions) <= length
        assert np.all(np.diff(segment.positions) == 1)
        assert not ends[segment.positions[:-1], segment.env_index].any()
        covered += [(segment.env_index, int(p)) for p in segment.positions]
    # Every step of every env is in exactly one segment.
    assert sorted(covered) == [(env, step) for env in range(ends.shape[1]) for step in range(len(ends))]
    # The whole segments are those of cut="whole"; each episode piece adds at most one shorter one.
    full = [(s.env_index, s.positions.tolist()) for s in segments if len(s.positions) == length]
    assert full == [(s.env_index, s.positions.tolist()) for s in whole]
    n_pieces = sum(len(np.unique(np.r_[0, np.flatnonzero(ends[:, env]) + 1, len(ends)])) - 1 for env in range(ends.shape[1]))
    assert len(segments) - len(whole) <= n_pieces
    # Every episode end closes a segment.
    closing = {(s.env_index, int(s.positions[-1])) for s in segments}
    assert {(int(env), int(step)) for step, env in zip(*np.nonzero(ends), strict=True)} <= closing


def test_partial_cut_queries_episodes_shorter_than_a_segment():
    # A new agent's MinAtar Breakout games last 6-10 steps: with 20-step segments cut="whole" has nothing to ask.
    lengths = [7, 6, 9, 10, 8]
    ends = np.zeros((sum(lengths), 1), dtype=bool)
    ends[np.cumsum(lengths) - 1, 0] = True
    positions = np.arange(len(ends))
    assert cut_segments(positions, ends, 20, cut="whole") == []
    segments = cut_segments(positions, ends, 20, cut="partial")
    assert [len(s.positions) for s in segments] == lengths
    assert [int(s.positions[-1]) for s in segments] == (np.cumsum(lengths) - 1).tolist()


def test_partial_remainder_sits_where_whole_segments_do_not():
    ends = np.zeros((12, 1), dtype=bool)
    ends[11, 0] = True
    positions = np.arange(12)
    start = cut_segments(positions, ends, 5, align="start", cut="partial")
    assert [s.positions.tolist() for s in start] == [[0, 1, 2, 3, 4], [5, 6, 7, 8, 9], [10, 11]]
    end = cut_segments(positions, ends, 5, align="end", cut="partial")
    assert [s.positions.tolist() for s in end] == [[0, 1], [2, 3, 4, 5, 6], [7, 8, 9, 10, 11]]


def test_segments_reject_an_unknown_cut():
    with pytest.raises(ValueError, match="cut must be one of"):
        cut_segments(np.arange(4), np.zeros((4, 1), dtype=bool), 2, cut="grid")  # type: ignore[arg-type]
