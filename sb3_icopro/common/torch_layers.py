"""Feature extractors for images and for lists of vehicles, next to SB3's own (``stable_baselines3.common.torch_layers``)."""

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


class EgoAttentionExtractor(BaseFeaturesExtractor):
    """Ego-attention over the rows of a vehicle-list observation (highway-env's ``Kinematics``), after Leurent and
    Mercier 2019 ("Social Attention for Autonomous Decision-Making in Dense Traffic").

    Every row (the ego vehicle first, then the observed vehicles) is embedded by the same MLP; the ego row's
    embedding then attends over all rows (``torch.nn.MultiheadAttention``), rows whose presence feature is 0 masked
    out. The features are the ego embedding and the attention's output, side by side. Unlike an MLP on the flattened
    list, the same weights judge every vehicle, whatever its slot in the list. Use it with
    ``policy_kwargs=dict(features_extractor_class=EgoAttentionExtractor)``.

    :param observation_space: a Box of shape ``(vehicles_count, n_features)`` or its flattened
        ``(vehicles_count * n_features,)``
    :param vehicles_count: rows of the observation (used to unflatten a flat one)
    :param embed_dim: units of the row embedding and of the attention
    :param n_heads: attention heads (must divide ``embed_dim``)
    :param presence_feature: the column that says whether a row holds a vehicle (> 0.5), or ``None`` when every row
        does
    """

    def __init__(
        self,
        observation_space: gym.Space,
        vehicles_count: int = 5,
        embed_dim: int = 64,
        n_heads: int = 4,
        presence_feature: int | None = 0,
    ) -> None:
        if not isinstance(observation_space, gym.spaces.Box) or len(observation_space.shape) not in (1, 2):
            raise TypeError(f"EgoAttentionExtractor needs a Box of vehicle rows, flat or 2-D, got {observation_space}")
        size = int(observation_space.shape[-1]) * (int(observation_space.shape[0]) if len(observation_space.shape) == 2 else 1)
        if len(observation_space.shape) == 2:
            vehicles_count = int(observation_space.shape[0])
        if vehicles_count < 1 or size % vehicles_count:
            raise ValueError(f"An observation of {size} values does not split into {vehicles_count} vehicle rows")
        if embed_dim % n_heads:
            raise ValueError(f"n_heads ({n_heads}) must divide embed_dim ({embed_dim})")
        super().__init__(observation_space, features_dim=2 * embed_dim)
        self.vehicles_count, self.n_features = vehicles_count, size // vehicles_count
        if presence_feature is not None and not 0 <= presence_feature < self.n_features:
            raise ValueError(f"presence_feature {presence_feature} is not a column of {self.n_features} features")
        self.presence_feature = presence_feature
        self.embedding = nn.Sequential(
            nn.Linear(self.n_features, embed_dim), nn.ReLU(), nn.Linear(embed_dim, embed_dim), nn.ReLU()
        )
        self.attention = nn.MultiheadAttention(embed_dim, n_heads, batch_first=True)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        rows = observations.reshape(-1, self.vehicles_count, self.n_features)
        embedded = self.embedding(rows)
        absent = th.zeros(rows.shape[:2], dtype=th.bool, device=rows.device)
        if self.presence_feature is not None:
            absent = rows[..., self.presence_feature] <= 0.5
            absent[:, 0] = False  # the ego row always takes part, so no query attends to nothing
        ego = embedded[:, :1]
        attended, _ = self.attention(ego, embedded, embedded, key_padding_mask=absent, need_weights=False)
        return th.cat([ego, attended], dim=2).flatten(1)


class MinAtarCNN(BaseFeaturesExtractor):
    """The network of MinAtar's DQN baseline (Young and Tian 2019): one 3x3 convolution with 16 filters, stride 1,
    and one 128-unit layer; the Q-values are a linear layer on top (``net_arch=[]``).

    :param observation_space: a MinAtar grid, channel-first ``(C, H, W)`` with values in {0, 1}
    :param features_dim: units of the last layer
    :param n_filters: filters of the convolution
    """

    def __init__(self, observation_space: gym.Space, features_dim: int = 128, n_filters: int = 16) -> None:
        if not isinstance(observation_space, gym.spaces.Box) or len(observation_space.shape) != 3:
            raise TypeError(f"MinAtarCNN needs a channel-first (C, H, W) Box grid, got {observation_space}")
        height, width = observation_space.shape[1:]
        if height < 3 or width < 3:
            raise ValueError(f"MinAtarCNN's 3x3 convolution needs a grid of at least 3x3, got {observation_space.shape}")
        super().__init__(observation_space, features_dim)
        self.cnn = nn.Sequential(
            nn.Conv2d(observation_space.shape[0], n_filters, kernel_size=3, stride=1), nn.ReLU(), nn.Flatten()
        )
        self.linear = nn.Sequential(nn.Linear(n_filters * (height - 2) * (width - 2), features_dim), nn.ReLU())

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.linear(self.cnn(observations.float()))
