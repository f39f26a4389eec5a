"""Feature extractors for image observations, next to SB3's own (``stable_baselines3.common.torch_layers``)."""

from __future__ import annotations

import gymnasium as gym
import torch as th
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn


class SmallAtariCNN(BaseFeaturesExtractor):
    """The smaller DQN network of Mnih et al. 2013 ("Playing Atari with Deep Reinforcement Learning").

    Two convolutions (16 filters 8x8 stride 4, 32 filters 4x4 stride 2) and one 256-unit layer, against SB3's
    ``NatureCNN`` (32/64/64 filters and 512 units, Mnih et al. 2015). For CPU runs: a forward and backward pass on
    84x84x4 frames costs a fraction of ``NatureCNN``'s (``benchmarks/cost.py`` measures both). Use it with
    ``policy_kwargs=dict(features_extractor_class=SmallAtariCNN)``.

    :param observation_space: an image space, channel-first (SB3's ``VecTransposeImage`` makes it so)
    :param features_dim: units of the last layer
    :param normalized_image: whether the images are already in [0, 1] (otherwise uint8 in [0, 255] is expected)
    """

    def __init__(self, observation_space: gym.Space, features_dim: int = 256, normalized_image: bool = False) -> None:
        if not isinstance(observation_space, gym.spaces.Box):
            raise TypeError(f"SmallAtariCNN needs a Box image observation space, got {observation_space}")
        if not is_image_space(observation_space, check_channels=False, normalized_image=normalized_image):
            raise ValueError(
                f"SmallAtariCNN needs image observations (channel-first, uint8 unless normalized_image=True), "
                f"got {observation_space}"
            )
        super().__init__(observation_space, features_dim)
        n_channels = observation_space.shape[0]
        self.cnn = nn.Sequential(
            nn.Conv2d(n_channels, 16, kernel_size=8, stride=4),
            nn.ReLU(),
            nn.Conv2d(16, 32, kernel_size=4, stride=2),
            nn.ReLU(),
            nn.Flatten(),
        )
        with th.no_grad():
            n_flatten = self.cnn(th.as_tensor(observation_space.sample()[None]).float()).shape[1]
        self.linear = nn.Sequential(nn.Linear(n_flatten, features_dim), nn.ReLU())

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.linear(self.cnn(observations))
