"""RLIF (Luo et al., ICLR 2024): the intervention itself is the reward signal."""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.dqn.policies import DQNPolicy

from sb3_icopro.common.corrective.dqn import CorrectiveDQN
from sb3_icopro.common.corrective.propagation import PropagationBatch


class RLIF(CorrectiveDQN):
    """RL from interventions: reward -1 on a transition whose state was corrected, 0 everywhere else; plain TD.

    The environment reward is unused. "All good" segments are not penalised (unlike the ICoPro reference code).
    Only 1-step TD: the intervention reward is not in the replay buffer, so SB3's n-step returns cannot carry it.

    :param policy: the policy model (``MlpPolicy``, ``CnnPolicy``, ``MultiInputPolicy``)
    :param env: the environment (its reward is ignored)
    :param intervention_penalty: the reward of a corrected transition (Luo et al.: -1)
    :param _init_setup_model: build the networks now
    :param kwargs: the parameters of :class:`~sb3_icopro.common.corrective.dqn.CorrectiveDQN` (``n_steps`` must be 1)
    """

    def __init__(
        self,
        policy: str | type[DQNPolicy],
        env: GymEnv | str,
        intervention_penalty: float = -1.0,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        kwargs.setdefault("n_steps", 1)
        super().__init__(policy, env, _init_setup_model=False, **kwargs)
        self.intervention_penalty = intervention_penalty
        if _init_setup_model:
            self._setup_model()

    def _check_hyperparameters(self) -> None:
        super()._check_hyperparameters()
        if self.n_steps != 1:
            raise ValueError(
                f"RLIF learns from 1-step TD only (its reward is not in the replay buffer): n_steps={self.n_steps}"
            )

    def propagation_loss(self, batch: PropagationBatch) -> dict[str, th.Tensor]:
        corrected = self.labeled_buffer.corrected_at(batch.positions, batch.env_indices)
        rewards = th.as_tensor(corrected * self.intervention_penalty, dtype=th.float32, device=self.device)
        samples = batch.samples._replace(rewards=rewards.view(-1, 1))
        return self.td_terms(PropagationBatch(samples, batch.positions, batch.env_indices), self.q_net(samples.observations))
