import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import ScriptedLabeler, first_state_correction
from stable_baselines3.common.envs import FakeImageEnv
from stable_baselines3.common.torch_layers import NatureCNN

from sb3_icopro import ICoPro
from sb3_icopro.common.torch_layers import EgoAttentionExtractor, SmallAtariCNN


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


def vehicle_rows(n_rows: int = 5, n_features: int = 7, seed: int = 0) -> th.Tensor:
    """Random Kinematics-like rows, every vehicle present (column 0 is the presence feature)."""
    rows = th.as_tensor(np.random.default_rng(seed).uniform(-1, 1, (2, n_rows, n_features)), dtype=th.float32)
    rows[..., 0] = 1.0
    return rows


def test_ego_attention_judges_vehicles_whatever_their_slot():
    extractor = EgoAttentionExtractor(gym.spaces.Box(-1.0, 1.0, (35,), np.float32))
    rows = vehicle_rows()
    features = extractor(rows.flatten(1))
    assert features.shape == (2, 128) and extractor.features_dim == 128
    swapped = rows[:, [0, 3, 2, 1, 4]]  # two other vehicles trade slots
    assert th.allclose(extractor(swapped.flatten(1)), features, atol=1e-6)
    ego_changed = rows.clone()
    ego_changed[:, 0, 1] += 0.5
    assert not th.allclose(extractor(ego_changed.flatten(1)), features)


def test_ego_attention_ignores_absent_vehicles():
    extractor = EgoAttentionExtractor(gym.spaces.Box(-1.0, 1.0, (5, 7), np.float32))
    rows = vehicle_rows()
    rows[:, 4, 0] = 0.0  # the last slot is empty: whatever else it holds must not matter
    features = extractor(rows)
    rows[:, 4, 1:] = th.randn(2, 6)
    assert th.allclose(extractor(rows), features, atol=1e-6)
    rows[:, 1:, 0] = 0.0  # only the ego vehicle: still finite
    assert bool(th.isfinite(extractor(rows)).all())


@pytest.mark.parametrize(
    "space, kwargs, message",
    [
        (gym.spaces.Box(-1.0, 1.0, (34,), np.float32), {}, "does not split into 5 vehicle rows"),
        (gym.spaces.Box(-1.0, 1.0, (35,), np.float32), {"n_heads": 3}, "must divide embed_dim"),
        (gym.spaces.Box(-1.0, 1.0, (35,), np.float32), {"presence_feature": 7}, "not a column of 7 features"),
        (gym.spaces.Discrete(3), {}, "needs a Box of vehicle rows"),
    ],
)
def test_ego_attention_rejects_what_it_cannot_split(space, kwargs, message):
    with pytest.raises((TypeError, ValueError), match=message):
        EgoAttentionExtractor(space, **kwargs)
