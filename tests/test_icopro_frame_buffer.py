"""ICoPro and its baselines on frame-stacked images: the buffer they choose, what they learn with it, several envs."""

import numpy as np
import pytest
import torch as th
from conftest import TINY_ICOPRO, FrameEnv, ScriptedLabeler, first_state_correction
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecFrameStack

from sb3_icopro import PVP, RLIF, DQfD, ICoPro
from sb3_icopro.common.frame_buffer import FrameStackReplayBuffer
from sb3_icopro.common.torch_layers import SmallAtariCNN
from sb3_icopro.envs.atari import make_atari_vec_env


def frame_env(n_envs=1, frame_shape=(36, 36, 1), vec_env_cls=DummyVecEnv, stack=4):
    episodes = [((23, False), (17, True)), ((31, True), (12, False))]
    venv = vec_env_cls([lambda i=i: FrameEnv(frame_shape, episodes[i % 2]) for i in range(n_envs)])
    return VecFrameStack(venv, stack) if stack > 1 else venv


def make(cls=ICoPro, env=None, labeler=None, **kwargs):
    env = env if env is not None else frame_env()
    labeler = labeler if labeler is not None else ScriptedLabeler(first_state_correction(1))
    own = {"finetune_max_epochs": 3} if issubclass(cls, ICoPro) else {}
    return cls("CnnPolicy", env, labeler=labeler, seed=0, **{**TINY_ICOPRO, **own, **kwargs})


def trained(model, steps):
    model.learn(steps)
    return model


def assert_same_parameters(a, b):
    for name, tensor in a.policy.state_dict().items():
        assert th.equal(tensor, b.policy.state_dict()[name]), name


@pytest.mark.parametrize("frame_shape", [(36, 36, 1), (1, 36, 36)])
def test_frame_stacked_images_get_the_frame_buffer(frame_shape):
    model = make(env=frame_env(frame_shape=frame_shape))
    buffer = model.replay_buffer
    assert isinstance(buffer, FrameStackReplayBuffer)
    # Channel-last stacks reach the policy transposed by SB3's VecTransposeImage: frames are on the first axis.
    assert (buffer.n_stack, buffer.channels_order, buffer.n_steps, buffer.gamma) == (4, "first", 3, model.gamma)
    assert buffer.observation_space.shape == (4, 36, 36)


def test_other_observations_and_an_explicit_class_get_sb3s_buffer():
    assert type(make(env=frame_env(stack=1)).replay_buffer) is NStepReplayBuffer  # images, not stacked
    explicit = make(replay_buffer_class=NStepReplayBuffer)
    assert type(explicit.replay_buffer) is NStepReplayBuffer and explicit.replay_buffer.n_steps == 3
    assert type(make(replay_buffer_class=ReplayBuffer, n_steps=1).replay_buffer) is ReplayBuffer
    with pytest.raises(ValueError, match="replay_buffer_kwargs has n_steps=5, the model n_steps=3"):
        make(replay_buffer_class=FrameStackReplayBuffer, replay_buffer_kwargs=dict(n_stack=4, n_steps=5))


@pytest.mark.parametrize(("cls", "kwargs"), [(ICoPro, {}), (DQfD, {}), (PVP, {}), (RLIF, {"n_steps": 1})])
def test_same_seed_same_network_with_either_buffer(cls, kwargs):
    """Sampling is SB3's, draw for draw: training with the frame buffer gives SB3's buffer's parameters exactly."""
    ours = trained(make(cls, **kwargs), 180)  # each model seeds numpy's global RNG when built: build, then train
    theirs = trained(make(cls, replay_buffer_class=NStepReplayBuffer if cls is not RLIF else ReplayBuffer, **kwargs), 180)
    assert isinstance(ours.replay_buffer, FrameStackReplayBuffer)
    assert not isinstance(theirs.replay_buffer, FrameStackReplayBuffer)
    assert ours.iteration == theirs.iteration == 3 and ours._n_updates == theirs._n_updates > 0
    assert len(ours.labeled_buffer) == len(theirs.labeled_buffer) > 0
    np.testing.assert_array_equal(ours.labeled_buffer.observations, theirs.labeled_buffer.observations)
    assert_same_parameters(ours, theirs)


def test_queries_show_the_stored_stacks_and_save_load_keeps_the_buffer(tmp_path):
    labeler = ScriptedLabeler(first_state_correction(1))
    model = trained(make(labeler=labeler), 120)
    for query in labeler.seen:
        stacks = model.replay_buffer.observations[query.buffer_positions, query.env_index]
        np.testing.assert_array_equal(query.observations, stacks)
        assert stacks.shape == (10, 4, 36, 36) and stacks[:, :3].any()  # whole stacks, older frames included
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")

    loaded = ICoPro.load(tmp_path / "model.zip", env=frame_env(), labeler=labeler)
    assert isinstance(loaded.replay_buffer, FrameStackReplayBuffer) and loaded.replay_buffer.n_steps == 3
    assert_same_parameters(model, loaded)
    obs = model.get_env().reset()
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    np.random.seed(0)
    theirs = model.replay_buffer.sample(32)
    np.random.seed(0)
    for a, b in zip(loaded.replay_buffer.sample(32), theirs, strict=True):
        assert th.equal(a, b)
    loaded.learn(60, reset_num_timesteps=False)
    assert loaded.iteration == 3

    without_env = ICoPro.load(tmp_path / "model.zip")
    assert isinstance(without_env.replay_buffer, FrameStackReplayBuffer)  # the choice made at creation
    explicit = make(replay_buffer_class=NStepReplayBuffer)
    explicit.save(tmp_path / "explicit.zip")
    assert type(ICoPro.load(tmp_path / "explicit.zip", env=frame_env()).replay_buffer) is NStepReplayBuffer


def test_two_envs_keep_the_iteration_semantics():
    """steps_per_iteration counts the steps of all envs: 2 envs make 30 steps each an iteration, in both columns."""
    labeler = ScriptedLabeler(first_state_correction(1))
    model = make(env=frame_env(n_envs=2), labeler=labeler, queries_per_iteration=6, gradient_steps=-1)
    iterations = []
    model.train = lambda *args, _train=model.train, **kwargs: (iterations.append(model.num_timesteps), _train(*args, **kwargs))
    model.learn(180)
    assert iterations == [60, 120, 180] and model.iteration == 3
    assert model.replay_buffer.buffer_size == 150 and model.replay_buffer.pos == 90
    # One pass over the transitions of the last 2 iterations, both envs: 60, then 120 and 120 transitions, batches of 16.
    assert model._n_updates == 4 + 8 + 8
    assert {query.env_index for query in labeler.seen} == {0, 1}
    for query in labeler.seen:
        first = 30 * (query.iteration - 1)
        assert first <= query.buffer_positions.min() and query.buffer_positions.max() < first + 30
        stored = model.replay_buffer.observations[query.buffer_positions, query.env_index]
        np.testing.assert_array_equal(query.observations, stored)


def test_subprocess_envs_train_as_dummy_envs():
    """SubprocVecEnv (as for Atari with n_envs > 1) gives the same collection, so the same network."""
    subprocess = trained(make(env=frame_env(n_envs=2, vec_env_cls=SubprocVecEnv)), 120)
    dummy = trained(make(env=frame_env(n_envs=2)), 120)
    subprocess.get_env().close()
    assert subprocess.iteration == dummy.iteration == 2
    assert_same_parameters(subprocess, dummy)


def test_atari_in_subprocesses_trains_as_in_this_process():
    """Pong with two envs, each in its own process: the iterations and the network of two envs in this process."""

    def train(vec_env_cls):
        env = make_atari_vec_env("PongNoFrameskip-v4", n_envs=2, seed=0, vec_env_cls=vec_env_cls)
        small = dict(features_extractor_class=SmallAtariCNN)
        model = trained(make(env=env, steps_per_iteration=100, finetune_max_epochs=1, policy_kwargs=small), 200)
        env.close()
        return model

    subprocess, dummy = train(SubprocVecEnv), train(DummyVecEnv)
    assert isinstance(subprocess.replay_buffer, FrameStackReplayBuffer) and subprocess.replay_buffer.pos == 100
    assert subprocess.iteration == dummy.iteration == 2 and subprocess.num_timesteps == 200
    assert subprocess._n_updates == dummy._n_updates > 0
    assert_same_parameters(subprocess, dummy)
