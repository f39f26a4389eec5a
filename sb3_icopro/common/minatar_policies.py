"""Q-network policies for MinAtar grids: :class:`~sb3_icopro.common.torch_layers.MinAtarCNN` features, then the
Q-values (plain or dueling) straight on its 128 units, as MinAtar's DQN baseline has them."""

from __future__ import annotations

from typing import Any

from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.dqn.policies import DQNPolicy

from sb3_icopro.common.policies import DuelingDQNPolicy
from sb3_icopro.common.torch_layers import MinAtarCNN


class MinAtarCnnPolicy(DQNPolicy):
    """SB3's ``DQNPolicy`` with MinAtar's network: :class:`MinAtarCNN` and a linear Q layer (no hidden trunk).

    :param observation_space: a channel-first MinAtar grid
    :param action_space: action space (discrete)
    :param lr_schedule: learning rate schedule
    :param net_arch: hidden sizes between the features and the Q layer; ``None`` means none
    :param features_extractor_class: features extractor to use
    :param kwargs: the other arguments of ``DQNPolicy``
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        net_arch: list[int] | None = None,
        features_extractor_class: type[BaseFeaturesExtractor] = MinAtarCNN,
        **kwargs: Any,
    ) -> None:
        net_arch = [] if net_arch is None else net_arch
        super().__init__(
            observation_space, action_space, lr_schedule, net_arch, features_extractor_class=features_extractor_class, **kwargs
        )


class DuelingMinAtarCnnPolicy(DuelingDQNPolicy):
    """:class:`~sb3_icopro.common.policies.DuelingDQNPolicy` on MinAtar's network: :class:`MinAtarCNN` features,
    then linear value and advantage streams (no trunk, no stream hidden layers).

    :param observation_space: a channel-first MinAtar grid
    :param action_space: action space (discrete)
    :param lr_schedule: learning rate schedule
    :param net_arch: hidden sizes of the shared trunk; ``None`` means none
    :param features_extractor_class: features extractor to use
    :param dueling_arch: hidden sizes of each stream; ``None`` means none
    :param kwargs: the other arguments of ``DuelingDQNPolicy``
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        net_arch: list[int] | None = None,
        features_extractor_class: type[BaseFeaturesExtractor] = MinAtarCNN,
        dueling_arch: list[int] | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            [] if net_arch is None else net_arch,
            features_extractor_class=features_extractor_class,
            dueling_arch=[] if dueling_arch is None else dueling_arch,
            **kwargs,
        )


#: Names an algorithm can merge into its ``policy_aliases``.
MINATAR_POLICY_ALIASES: dict[str, type[BasePolicy]] = {
    "MinAtarCnnPolicy": MinAtarCnnPolicy,
    "DuelingMinAtarCnnPolicy": DuelingMinAtarCnnPolicy,
}
