import numpy as np
import pytest
from gymnasium import spaces

from sb3_icopro.common.labeled_buffer import LabelBufferFullError, LabeledBuffer


def make_buffer(capacity=10):
    return LabeledBuffer(capacity, spaces.Box(-1, 1, (3,), np.float32), spaces.Discrete(4), device="cpu")


def test_add_get_and_capacity_is_all_or_nothing():
    buffer = make_buffer(capacity=5)
    buffer.add(np.ones((3, 3), np.float32), np.array([0, 1, 2]))
    with pytest.raises(LabelBufferFullError, match="labeled_buffer_size"):
        buffer.add(np.zeros((3, 3), np.float32), np.array([3, 3, 3]))
    assert len(buffer) == 3
    obs, actions = buffer.get(np.arange(3))
    assert actions.tolist() == [0, 1, 2] and obs.shape == (3, 3)


def test_balance_weights_give_corrections_their_share_and_average_one():
    buffer = make_buffer(capacity=10)
    assert buffer.balance_weights(np.arange(0), 0.5) is None  # empty
    buffer.add(np.zeros((8, 3), np.float32), np.zeros(8, np.int64), is_correction=np.zeros(8, np.int64))
    assert buffer.balance_weights(np.arange(8), 0.5) is None  # no corrections: nothing to balance
    buffer.add(np.zeros((2, 3), np.float32), np.ones(2, np.int64), is_correction=np.ones(2, np.int64))
    assert buffer.balance_weights(np.arange(10), None) is None
    weights = buffer.balance_weights(np.arange(10), 0.5)
    assert weights is not None
    assert np.allclose(weights[8:].numpy(), 0.5 * 10 / 2) and np.allclose(weights[:8].numpy(), 0.5 * 10 / 8)
    assert np.isclose(float(weights.mean()), 1.0) and np.isclose(float(weights[8:].sum() / weights.sum()), 0.5)
    # The labels' own proportion (2 of 10) gives every label weight 1.
    assert np.allclose(buffer.balance_weights(np.array([0, 9, 9]), 0.2).numpy(), 1.0)


def test_rejects_actions_outside_the_space():
    buffer = make_buffer()
    with pytest.raises(ValueError, match=r"0\.\.3"):
        buffer.add(np.zeros((1, 3), np.float32), np.array([4]))
    assert len(buffer) == 0


def test_links_follow_the_env_buffer_and_survive_its_wraparound():
    buffer = make_buffer()
    buffer.attach_env_buffer(buffer_size=8, n_envs=2)
    buffer.add(np.zeros((2, 3), np.float32), np.array([2, 3]), env_positions=np.array([5, 6]), env_index=1)
    assert buffer.label_actions_at(np.array([5, 6, 5]), np.array([1, 1, 0])).tolist() == [2, 3, -1]
    buffer.forget_env_position(5)  # the replay buffer overwrites slot 5
    assert buffer.label_actions_at(np.array([5, 6]), np.array([1, 1])).tolist() == [-1, 3]
    assert len(buffer) == 2 and buffer.env_position[:2].tolist() == [-1, 6]


def test_save_load_round_trip(tmp_path):
    buffer = make_buffer()
    obs = np.random.default_rng(0).uniform(-1, 1, (4, 3)).astype(np.float32)
    buffer.add(obs, np.array([0, 1, 2, 3]), agent_actions=np.array([1, 1, 1, 1]), iteration=7, segment=2)
    path = tmp_path / "labels.npz"
    buffer.save(path)
    restored = make_buffer()
    restored.load(path)
    assert len(restored) == 4
    np.testing.assert_array_equal(restored.observations[:4], obs)
    assert restored.actions[:4].tolist() == [0, 1, 2, 3]
    assert restored.iteration[:4].tolist() == [7] * 4 and restored.segment[0] == 2
    with np.load(path, allow_pickle=False) as archive:  # loadable without pickle
        assert "observations" in archive.files


def test_corrupted_or_mismatched_files_fail_clearly_and_keep_what_is_held(tmp_path):
    buffer = make_buffer()
    buffer.add(np.zeros((2, 3), np.float32), np.array([0, 1]))
    path = tmp_path / "labels.npz"
    buffer.save(path)
    data = path.read_bytes()
    (tmp_path / "torn.npz").write_bytes(data[: len(data) // 2])
    target = make_buffer()
    target.add(np.ones((1, 3), np.float32), np.array([3]))
    with pytest.raises(ValueError, match=r"torn\.npz"):
        target.load(tmp_path / "torn.npz")
    other = LabeledBuffer(10, spaces.Box(-1, 1, (5,), np.float32), spaces.Discrete(4), device="cpu")
    with pytest.raises(ValueError, match="observation shape"):
        other.load(path)
    assert len(target) == 1 and target.actions[0] == 3


def test_dict_observations():
    space = spaces.Dict({"a": spaces.Box(0, 1, (2,), np.float32), "b": spaces.Discrete(3)})
    buffer = LabeledBuffer(5, space, spaces.Discrete(2), device="cpu")
    buffer.add({"a": np.ones((2, 2), np.float32), "b": np.array([[1], [2]])}, np.array([0, 1]))
    restored = LabeledBuffer(5, space, spaces.Discrete(2), device="cpu")
    restored.load_bytes(buffer.to_bytes())
    obs, actions = restored.get(np.arange(2))
    assert set(obs) == {"a", "b"} and actions.tolist() == [0, 1]
