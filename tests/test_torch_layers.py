import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import ScriptedLabeler, first_state_correction
from stable_baselines3.common.envs import FakeImageEnv
from stable_baselines3.common.torch_layers import NatureCNN

from sb3_icopro import ICoPro
from sb3_icopro.common.torch_layers import SmallAtariCNN


def test_small_cnn_on_atari_frames_is_smaller_than_nature_cnn():
    space = gym.spaces.Box(0, 255, (4, 84, 84), np.uint8)
    small, nature = SmallAtariCNN(space), NatureCNN(space)
    frames = th.as_tensor(np.stack([space.sample() for _ in range(3)])).float() / 255
    features = small(frames)
    assert features.shape == (3, 256) and small.features_dim == 256
    assert bool((features >= 0).all())  # ReLU output
    n_small = sum(p.numel() for p in small.parameters())
    n_nature = sum(p.numel() for p in nature.parameters())
    assert n_small < n_nature / 2


@pytest.mark.parametrize(
    "space, error",
    [
        (gym.spaces.Box(-1.0, 1.0, (8,), np.float32), ValueError),
        (gym.spaces.Discrete(3), TypeError),
    ],
)
def test_small_cnn_rejects_non_image_spaces(space, error):
    with pytest.raises(error, match="SmallAtariCNN needs"):
        SmallAtariCNN(space)


def test_icopro_with_small_cnn_learns_and_reloads(tmp_path):
    env = FakeImageEnv(screen_height=40, screen_width=40, n_channels=1, discrete=True)
    model = ICoPro(
        "CnnPolicy",
        env,
        labeler=ScriptedLabeler(first_state_correction(2)),
        finetune_max_epochs=5,
        steps_per_iteration=60,
        buffer_size=500,
        batch_size=16,
        policy_kwargs=dict(features_extractor_class=SmallAtariCNN, features_extractor_kwargs=dict(features_dim=32)),
    )
    model.learn(120)
    assert len(model.labeled_buffer) > 0
    assert isinstance(model.q_net.features_extractor, SmallAtariCNN)
    model.save(tmp_path / "model")
    loaded = ICoPro.load(tmp_path / "model", env=env)
    assert isinstance(loaded.q_net.features_extractor, SmallAtariCNN) and loaded.q_net.features_extractor.features_dim == 32
    obs, _ = env.reset(seed=0)
    obs = obs.transpose(2, 0, 1)[None]  # channel-first, as the policy's VecTransposeImage makes it
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
