"""PVP, proxy value propagation (Peng et al., NeurIPS 2023), on offline corrections."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.dqn.policies import DQNPolicy

from sb3_icopro.common.corrective.dqn import CorrectiveDQN
from sb3_icopro.common.corrective.propagation import PropagationBatch
from sb3_icopro.common.losses import proxy_value_loss


class PVP(CorrectiveDQN):
    """Proxy value propagation: labels set proxy values, TD with zero reward spreads them; the env reward is unused.

    On a labeled state, Q(s, a^L) is pushed to +1 and, where the agent acted otherwise, Q(s, a_agent) to -1 (MSE),
    on labels drawn from the labeled buffer; every transition gets TD learning with reward 0. No finetune phase.

    :param policy: the policy model (``MlpPolicy``, ``CnnPolicy``, ``MultiInputPolicy``)
    :param env: the environment (its reward is ignored)
    :param proxy_value_weight: weight of the proxy-value (MSE) term beside the TD term (Peng et al.: 1)
    :param _init_setup_model: build the networks now
    :param kwargs: the parameters of :class:`~sb3_icopro.common.corrective.dqn.CorrectiveDQN`
    """

    def __init__(
        self,
        policy: str | type[DQNPolicy],
        env: GymEnv | str,
        proxy_value_weight: float = 1.0,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        super().__init__(policy, env, _init_setup_model=False, **kwargs)
        self.proxy_value_weight = proxy_value_weight
        if _init_setup_model:
            self._setup_model()

    def propagation_loss(self, batch: PropagationBatch) -> dict[str, th.Tensor]:
        terms = self.td_terms(batch, self.q_net(batch.samples.observations), zero_reward=True)
        if len(self.labeled_buffer) > 0:
            terms["proxy_value_loss"] = self.proxy_value_weight * self.proxy_value_loss()
        return terms

    def proxy_value_loss(self) -> th.Tensor:
        """MSE(Q(s, a^L), +1) + MSE(Q(s, a_agent), -1) where the agent's action differs from the label."""
        labels = self.labeled_buffer
        indices = np.random.randint(0, len(labels), size=self.batch_size)
        observations, label_actions = labels.get(indices, self._vec_normalize_env)
        agent_actions = th.as_tensor(labels.agent_actions[indices], device=self.device)  # type: ignore[attr-defined]
        return pvp_loss(self.q_net(observations), label_actions, agent_actions)


def pvp_loss(q_values: th.Tensor, label_actions: th.Tensor, agent_actions: th.Tensor) -> th.Tensor:
    """PVP's proxy-value loss on a batch of labeled states.

    :param q_values: (N, n_actions)
    :param label_actions: (N,) the labels, whose value is pushed to +1
    :param agent_actions: (N,) the agent's actions there (-1 when unknown); pushed to -1 where they differ from the
        label, ignored where equal (an "all good" label) or unknown
    :return: mean over the batch of (Q(s, a^L) - 1)^2 + [a != a^L] (Q(s, a) + 1)^2
    """
    q_label = q_values.gather(1, label_actions.long().view(-1, 1)).squeeze(1)
    wrong = (agent_actions >= 0) & (agent_actions != label_actions)
    q_agent = q_values.gather(1, agent_actions.clamp(min=0).long().view(-1, 1)).squeeze(1)
    return proxy_value_loss(q_label, q_agent, wrong)
