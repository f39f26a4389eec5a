"""Dueling Q-networks (Wang et al. 2016, "Dueling Network Architectures for Deep RL") for SB3's DQN family.

The ICoPro reference code uses a dueling head on highway: a 128-128 MLP trunk, then separate 128-unit value and
advantage streams, combined as ``Q = V + A - mean_a A``. These classes plug into SB3's ``DQN`` (and every
subclass of it) as ordinary policies: pass the class, or one of ``DUELING_POLICY_ALIASES`` where the algorithm
has merged them into its ``policy_aliases``.
"""

from __future__ import annotations

from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    FlattenExtractor,
    NatureCNN,
    create_mlp,
)
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.dqn.policies import DQNPolicy, QNetwork
from torch import nn

from sb3_icopro.common.torch_layers import SmallAtariCNN

#: Trunk and stream sizes of the ICoPro reference network (highway): features -> 128 -> 128, then V and A streams.
DEFAULT_MLP_NET_ARCH = [128, 128]
DEFAULT_MLP_DUELING_ARCH = [128]
#: With ``NatureCNN`` (whose features already end in a 512-unit layer) there is no further trunk, and each stream
#: has 512 units, as in the Atari network of Wang et al. 2016.
DEFAULT_CNN_NET_ARCH: list[int] = []
DEFAULT_CNN_DUELING_ARCH = [512]


class DuelingHead(nn.Module):
    """Maps features to Q-values through a shared trunk and separate value and advantage streams.

    ``Q(s, a) = V(s) + A(s, a) - mean_a' A(s, a')``: subtracting the mean makes the split identifiable (the
    advantages average to zero, so ``V`` is the mean of the Q-values) without changing the greedy action.

    :param features_dim: size of the features that come in
    :param n_actions: number of discrete actions (outputs of the advantage stream)
    :param net_arch: hidden sizes of the shared trunk (may be empty)
    :param dueling_arch: hidden sizes of each stream (may be empty: then each stream is one linear layer)
    :param activation_fn: activation after every hidden layer
    """

    def __init__(
        self,
        features_dim: int,
        n_actions: int,
        net_arch: list[int],
        dueling_arch: list[int],
        activation_fn: type[nn.Module] = nn.ReLU,
    ) -> None:
        super().__init__()
        # output_dim=0: create_mlp stops after the last hidden layer and its activation.
        self.trunk = nn.Sequential(*create_mlp(features_dim, 0, net_arch, activation_fn))
        latent_dim = net_arch[-1] if net_arch else features_dim
        self.value_net = nn.Sequential(*create_mlp(latent_dim, 1, dueling_arch, activation_fn))
        self.advantage_net = nn.Sequential(*create_mlp(latent_dim, n_actions, dueling_arch, activation_fn))

    def value_and_advantage(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """The two streams before they are combined.

        :param features: features, shape (batch, features_dim)
        :return: values, shape (batch, 1), and raw (not yet centred) advantages, shape (batch, n_actions)
        """
        latent = self.trunk(features)
        return self.value_net(latent), self.advantage_net(latent)

    def forward(self, features: th.Tensor) -> th.Tensor:
        """Q-values from features.

        :param features: features, shape (batch, features_dim)
        :return: Q-values, shape (batch, n_actions)
        """
        value, advantage = self.value_and_advantage(features)
        return value + advantage - advantage.mean(dim=1, keepdim=True)


class DuelingQNetwork(QNetwork):
    """SB3's ``QNetwork`` with a dueling head (:class:`DuelingHead`) in place of its MLP.

    The head sits in ``self.q_net``, where the parent keeps its MLP, so ``forward`` (features extractor, then
    ``q_net``) and the greedy ``_predict`` are the parent's.

    :param observation_space: observation space
    :param action_space: action space (discrete)
    :param features_extractor: the features extractor, already built
    :param features_dim: size of its output
    :param net_arch: hidden sizes of the shared trunk after the features extractor; ``None`` means
        ``DEFAULT_MLP_NET_ARCH`` ([128, 128])
    :param activation_fn: activation after every hidden layer
    :param normalize_images: whether to divide image observations by 255
    :param dueling_arch: hidden sizes of each of the value and advantage streams; ``None`` means
        ``DEFAULT_MLP_DUELING_ARCH`` ([128])
    """

    q_net: DuelingHead  # type: ignore[assignment]  # the parent declares its MLP, an nn.Sequential

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
        dueling_arch: list[int] | None = None,
    ) -> None:
        net_arch = list(DEFAULT_MLP_NET_ARCH) if net_arch is None else net_arch
        super().__init__(
            observation_space,
            action_space,
            features_extractor=features_extractor,
            features_dim=features_dim,
            net_arch=net_arch,
            activation_fn=activation_fn,
            normalize_images=normalize_images,
        )
        self.dueling_arch = list(DEFAULT_MLP_DUELING_ARCH) if dueling_arch is None else dueling_arch
        # Replaces the plain MLP the parent built, so that its parameters neither reach the optimizer nor the
        # state dict.
        self.q_net = DuelingHead(features_dim, int(self.action_space.n), self.net_arch, self.dueling_arch, activation_fn)

    def value_and_advantage(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """The value and (raw) advantage streams for a batch of observations, e.g. for logging or analysis.

        :param obs: observations, already on the network's device
        :return: values, shape (batch, 1), and raw advantages, shape (batch, n_actions)
        """
        return self.q_net.value_and_advantage(self.extract_features(obs, self.features_extractor))

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(dueling_arch=self.dueling_arch)
        return data


class DuelingDQNPolicy(DQNPolicy):
    """SB3's ``DQNPolicy`` with dueling Q-networks (online and target both :class:`DuelingQNetwork`).

    Defaults follow the features extractor: with ``NatureCNN`` no trunk after the CNN features and 512-unit
    streams (the Atari network of Wang et al. 2016); with any other extractor the ICoPro reference network, a
    [128, 128] trunk and 128-unit streams.

    :param observation_space: observation space
    :param action_space: action space (discrete)
    :param lr_schedule: learning rate schedule
    :param net_arch: hidden sizes of the shared trunk; ``None`` means [] with ``NatureCNN``, else [128, 128]
    :param activation_fn: activation after every hidden layer
    :param features_extractor_class: features extractor to use
    :param features_extractor_kwargs: keyword arguments for the features extractor
    :param normalize_images: whether to divide image observations by 255
    :param optimizer_class: optimizer to use
    :param optimizer_kwargs: keyword arguments for the optimizer, the learning rate excluded
    :param dueling_arch: hidden sizes of each of the value and advantage streams; ``None`` means [512] with
        ``NatureCNN``, else [128]
    """

    q_net: DuelingQNetwork
    q_net_target: DuelingQNetwork

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        dueling_arch: list[int] | None = None,
    ) -> None:
        # SmallAtariCNN, like NatureCNN, already ends in a fully connected layer.
        is_nature_cnn = issubclass(features_extractor_class, NatureCNN | SmallAtariCNN)
        if net_arch is None:
            net_arch = list(DEFAULT_CNN_NET_ARCH if is_nature_cnn else DEFAULT_MLP_NET_ARCH)
        if dueling_arch is None:
            dueling_arch = list(DEFAULT_CNN_DUELING_ARCH if is_nature_cnn else DEFAULT_MLP_DUELING_ARCH)
        # Set before the parent's __init__, which builds the networks (make_q_net) before it returns.
        self.dueling_arch = dueling_arch
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=net_arch,
            activation_fn=activation_fn,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
        )

    def make_q_net(self) -> DuelingQNetwork:
        """Build one dueling Q-network with its own features extractor.

        :return: the network, on the policy's device
        """
        net_args = self._update_features_extractor(self.net_args, features_extractor=None)
        return DuelingQNetwork(**net_args, dueling_arch=self.dueling_arch).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(dueling_arch=self.dueling_arch)
        return data


DuelingMlpPolicy = DuelingDQNPolicy


class DuelingCnnPolicy(DuelingDQNPolicy):
    """:class:`DuelingDQNPolicy` for image observations: ``NatureCNN`` features, no trunk, 512-unit streams.

    :param observation_space: observation space
    :param action_space: action space (discrete)
    :param lr_schedule: learning rate schedule
    :param net_arch: hidden sizes of the shared trunk; ``None`` means [] with ``NatureCNN``, else [128, 128]
    :param activation_fn: activation after every hidden layer
    :param features_extractor_class: features extractor to use
    :param features_extractor_kwargs: keyword arguments for the features extractor
    :param normalize_images: whether to divide image observations by 255
    :param optimizer_class: optimizer to use
    :param optimizer_kwargs: keyword arguments for the optimizer, the learning rate excluded
    :param dueling_arch: hidden sizes of each stream; ``None`` means [512] with ``NatureCNN``, else [128]
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = NatureCNN,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        dueling_arch: list[int] | None = None,
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=net_arch,
            activation_fn=activation_fn,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            dueling_arch=dueling_arch,
        )


class DuelingMultiInputPolicy(DuelingDQNPolicy):
    """:class:`DuelingDQNPolicy` for dict observations: ``CombinedExtractor`` features, [128, 128] trunk, 128-unit
    streams.

    :param observation_space: observation space (a ``Dict``)
    :param action_space: action space (discrete)
    :param lr_schedule: learning rate schedule
    :param net_arch: hidden sizes of the shared trunk; ``None`` means [128, 128]
    :param activation_fn: activation after every hidden layer
    :param features_extractor_class: features extractor to use
    :param features_extractor_kwargs: keyword arguments for the features extractor
    :param normalize_images: whether to divide image observations by 255
    :param optimizer_class: optimizer to use
    :param optimizer_kwargs: keyword arguments for the optimizer, the learning rate excluded
    :param dueling_arch: hidden sizes of each stream; ``None`` means [128]
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = CombinedExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        dueling_arch: list[int] | None = None,
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=net_arch,
            activation_fn=activation_fn,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            dueling_arch=dueling_arch,
        )


#: Names an algorithm can merge into its ``policy_aliases`` (``{**DQN.policy_aliases, **DUELING_POLICY_ALIASES}``).
DUELING_POLICY_ALIASES: dict[str, type[BasePolicy]] = {
    "DuelingMlpPolicy": DuelingMlpPolicy,
    "DuelingCnnPolicy": DuelingCnnPolicy,
    "DuelingMultiInputPolicy": DuelingMultiInputPolicy,
}
