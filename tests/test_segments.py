import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from sb3_icopro.common.segments import cut_segments


def test_segments_split_at_episode_ends():
    positions = np.arange(10, 22) % 16  # wraps around the buffer end
    ends = np.zeros((12, 1), dtype=bool)
    ends[4, 0] = True  # the first episode ends at position 14: [13, 14] and the final [5] are too short
    segments = cut_segments(positions, ends, 3)
    assert [s.positions.tolist() for s in segments] == [[10, 11, 12], [15, 0, 1], [2, 3, 4]]


@settings(max_examples=200, deadline=None)
@given(
    ends=arrays(bool, st.tuples(st.integers(1, 60), st.integers(1, 3))),
    length=st.integers(1, 12),
)
def test_segments_never_cross_episodes_nor_overlap(ends, length):
    positions = np.arange(len(ends))
    segments = cut_segments(positions, ends, length)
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
