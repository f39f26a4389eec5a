"""A trained model (or any object with ``predict``) used as a simulated labeler."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
import torch as th

from sb3_icopro.experts.base import ScriptedExpert
from sb3_icopro.labelers.base import Correction, Labeler, Query


class Predictor(Protocol):
    """Anything with SB3's ``predict`` signature: an SB3 model, or a scripted expert."""

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = False
    ) -> tuple[np.ndarray, Any]: ...


def q_values_of(model: Any, observations: np.ndarray | dict[str, np.ndarray]) -> np.ndarray | None:
    """Expected Q-values (N, n_actions) of a value-based SB3 model, or ``None`` when it has none.

    DQN-family policies expose ``q_net``; QR-DQN's quantiles are averaged into expected values.
    """
    policy = getattr(model, "policy", None)
    if policy is None or not hasattr(policy, "obs_to_tensor"):
        return None
    obs_tensor, _ = policy.obs_to_tensor(observations)
    with th.no_grad():
        if hasattr(policy, "q_net"):
            return policy.q_net(obs_tensor).cpu().numpy()
        if hasattr(policy, "quantile_net"):
            return policy.quantile_net(obs_tensor).mean(dim=1).cpu().numpy()
    return None


class OracleLabeler(Labeler):
    """Corrects the agent with another policy's actions.

    With Q-values (DQN family), the states with the largest ``q_diff = Q(s, a_oracle) - Q(s, a_agent) > 0`` are
    corrected; without them, the earliest states where the oracle's action differs from the agent's.

    :param model: the oracle: an SB3 model, or any object with ``predict(obs, deterministic=True)``
    :param corrections_per_segment: how many states of a segment to correct at most (reference: 1);
        ``None`` corrects every state that needs it
    """

    def __init__(self, model: Predictor, corrections_per_segment: int | None = 1) -> None:
        if corrections_per_segment is not None and corrections_per_segment < 1:
            raise ValueError(f"corrections_per_segment must be >= 1 or None, got {corrections_per_segment}")
        self.model = model
        self.corrections_per_segment = corrections_per_segment

    def label(self, queries: Sequence[Query]) -> list[Correction]:
        return [self._correct(query) for query in queries]

    def _correct(self, query: Query) -> Correction:
        if isinstance(self.model, ScriptedExpert):
            # Scripted experts may read the step's info (e.g. the emulator RAM).
            oracle_actions, _ = self.model.predict(query.observations, infos=query.infos)  # type: ignore[arg-type]
        else:
            oracle_actions, _ = self.model.predict(query.observations, deterministic=True)
        oracle_actions = np.asarray(oracle_actions).reshape(-1)
        wrong = np.flatnonzero(oracle_actions != query.actions)
        q_values = q_values_of(self.model, query.observations)
        if q_values is not None:
            steps = np.arange(len(query))
            q_diff = q_values[steps, oracle_actions] - q_values[steps, query.actions]
            wrong = wrong[q_diff[wrong] > 0]
            wrong = wrong[np.argsort(-q_diff[wrong], kind="stable")]
        chosen = wrong[: self.corrections_per_segment]
        return Correction({int(step): int(oracle_actions[step]) for step in sorted(chosen)})

    @property
    def name(self) -> str:
        return f"OracleLabeler({type(self.model).__name__})"
