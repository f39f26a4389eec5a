"""DQfD-style learning (Hester et al., AAAI 2018) from corrections: TD and the margin loss in every step."""

from __future__ import annotations

from typing import Any

from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.dqn.policies import DQNPolicy

from sb3_icopro.icopro.icopro import ICoPro


class DQfD(ICoPro):
    """TD on the proxy reward (1-step and n-step) plus the large-margin loss on labels, in every gradient step.

    This is ICoPro without its finetune phase and without pseudo-labels: same queries, same schedule, same losses
    otherwise. DQfD's L2 regularisation can be had with ``policy_kwargs=dict(optimizer_kwargs=dict(weight_decay=...))``.

    :param policy: the policy model (``MlpPolicy``, ``CnnPolicy``, ``MultiInputPolicy``)
    :param env: the environment; its reward is the proxy reward
    :param label_weight: weight of the margin loss (Hester et al.'s lambda_2: 1)
    :param _init_setup_model: build the networks now
    :param kwargs: ICoPro's remaining parameters (``margin``, ``n_steps``, ...); ``use_finetune`` and
        ``use_pseudo_labels`` are fixed to False
    """

    def __init__(
        self,
        policy: str | type[DQNPolicy],
        env: GymEnv | str,
        label_weight: float = 1.0,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        for fixed in ("use_finetune", "use_pseudo_labels"):
            if kwargs.pop(fixed, False):
                raise ValueError(f"DQfD has no {fixed.removeprefix('use_')}: use ICoPro for that")
        super().__init__(
            policy,
            env,
            label_weight=label_weight,
            use_finetune=False,
            use_pseudo_labels=False,
            _init_setup_model=_init_setup_model,
            **kwargs,
        )
