"""FrameStackReplayBuffer against SB3's buffers: the same stored transitions, the same samples, a fraction of the memory."""

import types
import warnings

import numpy as np
import pytest
import torch as th
from conftest import FrameEnv
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack, VecTransposeImage

from sb3_icopro.common.frame_buffer import FrameStackReplayBuffer, StackedFrames, frame_stack_of
from sb3_icopro.common.replay import observations_at, transitions_at


def stacked_env(frame_shape, episodes_per_env, n_stack, channels_order, zero_frames=0.0, seed=0):
    envs = [lambda e=e: FrameEnv(frame_shape, e, zero_frames=zero_frames) for e in episodes_per_env]
    venv = VecFrameStack(DummyVecEnv(envs), n_stack, channels_order=channels_order)
    venv.seed(seed)
    return venv


def collect(venv, buffers, n_steps, resets=(), seed=0):
    """Step ``venv`` with random actions and store each transition in every buffer with SB3's own storing code."""
    rng = np.random.default_rng(seed)
    obs = venv.reset()
    # OffPolicyAlgorithm._store_transition reads only these attributes (and sets _last_obs, _last_original_obs).
    storers = [types.SimpleNamespace(_vec_normalize_env=None, _last_obs=obs) for _ in buffers]
    for step in range(n_steps):
        if step in resets:  # an env reset without an episode end, as a second learn() call makes
            obs = venv.reset()
            for storer in storers:
                storer._last_obs = obs
        actions = rng.integers(0, venv.action_space.n, venv.num_envs)
        new_obs, rewards, dones, infos = venv.step(actions)
        for storer, buffer in zip(storers, buffers, strict=True):
            OffPolicyAlgorithm._store_transition(storer, buffer, actions, new_obs, rewards, dones, infos)
    return buffers


def assert_samples_equal(ours, theirs):
    assert type(ours) is type(theirs)
    for name, a, b in zip(ours._fields, ours, theirs, strict=True):
        if a is None or b is None:
            assert a is None and b is None, name
        else:
            assert a.dtype == b.dtype and th.equal(a, b), name


def every_transition(buffer):
    size = buffer.size()
    positions = np.repeat(np.arange(size), buffer.n_envs)
    env_indices = np.tile(np.arange(buffer.n_envs), size)
    order = np.argsort(env_indices, kind="stable")
    return positions[order], env_indices[order]


@st.composite
def scenarios(draw):
    n_envs = draw(st.integers(1, 3))
    episode = st.tuples(st.integers(1, 9), st.booleans())  # (length, truncated rather than terminated)
    per_env = draw(st.integers(2, 12))
    n_steps = draw(st.integers(1, 3 * per_env + 6))
    return dict(
        n_envs=n_envs,
        n_stack=draw(st.integers(1, 4)),
        channels=draw(st.sampled_from([1, 2])),
        channels_order=draw(st.sampled_from(["first", "last"])),
        episodes=[draw(st.lists(episode, min_size=1, max_size=5)) for _ in range(n_envs)],
        zero_frames=draw(st.sampled_from([0.0, 0.3])),
        buffer_size=per_env * n_envs,
        steps=n_steps,
        resets=draw(st.sets(st.integers(0, n_steps - 1), max_size=2)),
        n_step=draw(st.integers(2, 5)),
        gamma=draw(st.sampled_from([0.5, 0.99])),
        frame_reserve=draw(st.sampled_from([0.0, 0.04])),
        seed=draw(st.integers(0, 1000)),
    )


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenarios())
def test_same_transitions_and_samples_as_sb3(case):
    """Random episodes (lengths, terminations, truncations, resets), several envs, wrap-around: SB3's samples."""
    frame = (case["channels"], 8, 8) if case["channels_order"] == "first" else (8, 8, case["channels"])
    venv = stacked_env(frame, case["episodes"], case["n_stack"], case["channels_order"], case["zero_frames"], case["seed"])
    space, actions, n_envs, size = venv.observation_space, venv.action_space, case["n_envs"], case["buffer_size"]
    frames = dict(n_stack=case["n_stack"], channels_order=case["channels_order"], frame_reserve=case["frame_reserve"])
    n_step = dict(n_steps=case["n_step"], gamma=case["gamma"])
    buffers = [
        ReplayBuffer(size, space, actions, "cpu", n_envs),
        FrameStackReplayBuffer(size, space, actions, "cpu", n_envs, **frames),
        NStepReplayBuffer(size, space, actions, "cpu", n_envs, **n_step),
        FrameStackReplayBuffer(size, space, actions, "cpu", n_envs, **frames, **n_step),
    ]
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="FrameStackReplayBuffer: episodes start more often")
        sb3_one, ours_one, sb3_n, ours_n = collect(venv, buffers, case["steps"], case["resets"], case["seed"])

    for sb3, ours in ((sb3_one, ours_one), (sb3_n, ours_n)):
        assert (ours.pos, ours.full) == (sb3.pos, sb3.full)
        every_slot = (np.arange(ours.buffer_size)[:, None], np.arange(n_envs)[None, :])  # unwritten slots too
        np.testing.assert_array_equal(ours.observations[every_slot], sb3.observations[every_slot])
        np.testing.assert_array_equal(ours.next_observations[every_slot], sb3.next_observations[every_slot])
        positions, env_indices = every_transition(sb3)
        for n_step_view in (False, True):
            assert_samples_equal(
                transitions_at(ours, positions, env_indices, n_step=n_step_view),
                transitions_at(sb3, positions, env_indices, n_step=n_step_view),
            )
        np.random.seed(case["seed"])
        theirs = sb3.sample(16)
        np.random.seed(case["seed"])
        assert_samples_equal(ours.sample(16), theirs)
        np.testing.assert_array_equal(
            observations_at(ours, positions, env_indices), observations_at(sb3, positions, env_indices)
        )


@pytest.mark.parametrize("transposed", [False, True])
def test_atari_sized_stacks_and_their_memory(transposed):
    """84x84 frames stacked by 4, channel-last as VecFrameStack makes them or channel-first after VecTransposeImage."""
    venv = stacked_env((84, 84, 1), [[(40, False), (25, True)], [(33, False)]], 4, None)
    if transposed:
        venv = VecTransposeImage(venv)
    expected_shape = (4, 84, 84) if transposed else (84, 84, 4)
    assert venv.observation_space.shape == expected_shape
    size = 100
    ours = FrameStackReplayBuffer(size, venv.observation_space, venv.action_space, "cpu", 2, n_stack=4, n_steps=5)
    assert ours.channels_order == ("first" if transposed else "last") and ours.frame_shape == (
        (1, 84, 84) if transposed else (84, 84, 1)
    )
    sb3 = NStepReplayBuffer(size, venv.observation_space, venv.action_space, "cpu", 2, n_steps=5)
    collect(venv, [ours, sb3], 130)
    assert ours.full and ours.observations.shape == sb3.observations.shape == (50, 2, *expected_shape)
    positions, env_indices = every_transition(sb3)
    for n_step_view in (False, True):
        assert_samples_equal(
            transitions_at(ours, positions, env_indices, n_step=n_step_view),
            transitions_at(sb3, positions, env_indices, n_step=n_step_view),
        )
    per_transition = sum(a.nbytes for a in vars(ours).values() if isinstance(a, np.ndarray)) / size
    sb3_per_transition = sum(a.nbytes for a in vars(sb3).values() if isinstance(a, np.ndarray)) / size
    assert sb3_per_transition > 2 * 4 * 84 * 84
    # One frame a transition, the ring's reserve for episode starts, a few bytes of bookkeeping (and a per-env copy
    # of the last next observation, which weighs much at this tiny size and nothing at a real one).
    frames_per_transition = ours.frames.nbytes / size
    assert 84 * 84 <= frames_per_transition < 1.2 * 84 * 84 and per_transition < sb3_per_transition / 5


def test_each_frame_is_stored_once():
    """With VecFrameStack, a transition adds one frame, and an episode start one more (its zero padding is not stored)."""
    venv = stacked_env((1, 8, 8), [[(7, False), (5, True)]], 4, "first")
    ours = FrameStackReplayBuffer(1000, venv.observation_space, venv.action_space, "cpu", 1, n_stack=4)
    collect(venv, [ours], 36)  # episodes of 7, 5, 7, 5, 7 and 5 steps: 6 starts
    assert ours.frames_written.tolist() == [36 + 6]


def test_growing_the_frame_ring_keeps_every_transition():
    venv = stacked_env((1, 4, 4), [[(1, False)]], 3, "first")  # every step a new episode: two frames a transition
    space, actions = venv.observation_space, venv.action_space
    ours = FrameStackReplayBuffer(20, space, actions, "cpu", 1, n_stack=3, frame_reserve=0.0)
    sb3 = ReplayBuffer(20, space, actions, "cpu", 1)
    capacity = ours.frame_capacity
    with pytest.warns(UserWarning, match="frame ring grew"):
        collect(venv, [ours, sb3], 50)
    assert ours.frame_capacity > capacity
    np.testing.assert_array_equal(ours.next_observations[np.arange(20), 0], sb3.next_observations[np.arange(20), 0])


def test_observations_that_are_not_frame_stacks_are_refused():
    venv = DummyVecEnv([lambda: FrameEnv((4, 8, 8), [(5, False)])])  # four random channels, not four stacked frames
    ours = FrameStackReplayBuffer(10, venv.observation_space, venv.action_space, "cpu", 1, n_stack=4)
    with pytest.raises(ValueError, match="not its observation shifted by one frame"):
        collect(venv, [ours], 2)


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({}, ValueError, "needs n_stack"),
        ({"n_stack": 3}, ValueError, "not a multiple of 3"),
        ({"n_stack": 4, "optimize_memory_usage": True}, ValueError, "leave optimize_memory_usage False"),
        ({"n_stack": 4, "channels_order": "middle"}, ValueError, "'first' or 'last'"),
    ],
)
def test_bad_arguments_are_refused(kwargs, error, message):
    venv = stacked_env((1, 8, 8), [[(5, False)]], 4, "first")
    with pytest.raises(error, match=message):
        FrameStackReplayBuffer(10, venv.observation_space, venv.action_space, "cpu", 1, **kwargs)


def test_stacked_frames_are_read_only_and_slice_lazily():
    venv = stacked_env((1, 8, 8), [[(5, False)], [(4, True)]], 4, "first")
    ours = FrameStackReplayBuffer(20, venv.observation_space, venv.action_space, "cpu", 2, n_stack=4)
    collect(venv, [ours], 8)
    column = ours.observations[:, 1:2]
    assert isinstance(column, StackedFrames) and column.shape == (10, 1, 4, 8, 8)
    np.testing.assert_array_equal(column[np.arange(8), 0], ours.observations[np.arange(8), 1])
    with pytest.raises(TypeError, match="store transitions with add"):
        ours.observations[0] = 0
    with pytest.raises(TypeError, match="index it"):
        np.asarray(ours.observations)


def test_frame_stack_detection():
    stacked = stacked_env((36, 36, 1), [[(5, False)]], 4, None)
    assert frame_stack_of(stacked, stacked.observation_space) == (4, "last")
    transposed = VecTransposeImage(stacked)
    assert frame_stack_of(transposed, transposed.observation_space) == (4, "first")
    first = stacked_env((1, 36, 36), [[(5, False)]], 3, None)
    assert frame_stack_of(first, first.observation_space) == (3, "first")
    plain = DummyVecEnv([lambda: FrameEnv((36, 36, 1))])
    assert frame_stack_of(plain, plain.observation_space) is None
    assert frame_stack_of(stacked_env((36, 36, 1), [[(5, False)]], 1, None), stacked.observation_space) is None


def test_sb3_dqn_learns_the_same_with_it():
    """A drop-in replay_buffer_class for SB3's own DQN: same seed, same network after training."""

    def train(**buffer):
        env = stacked_env((36, 36, 1), [[(30, False), (20, True)]], 4, None, seed=1)
        model = DQN("CnnPolicy", env, learning_starts=50, train_freq=10, batch_size=16, buffer_size=150, seed=3, **buffer)
        model.learn(200)
        return model

    ours = train(replay_buffer_class=FrameStackReplayBuffer, replay_buffer_kwargs=dict(n_stack=4, n_steps=3))
    theirs = train(n_steps=3)
    assert isinstance(ours.replay_buffer, FrameStackReplayBuffer) and type(theirs.replay_buffer) is NStepReplayBuffer
    assert ours._n_updates == theirs._n_updates > 0
    for name, tensor in theirs.policy.state_dict().items():
        assert th.equal(tensor, ours.policy.state_dict()[name]), name
