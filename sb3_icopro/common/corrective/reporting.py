"""What a corrective algorithm logs under ``diagnostics/``: whether the labels stick, and what the labeler says."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.utils import obs_as_tensor

from sb3_icopro.common.batching import TensorObservations
from sb3_icopro.common.diagnostics import LabelFit, disagreement_share
from sb3_icopro.common.replay import observations_at
from sb3_icopro.labels.types import Correction, Labeler, Query


class DiagnosticsLogging(OffPolicyAlgorithm):
    """Mixin of :class:`~sb3_icopro.common.corrective.base.CorrectiveAlgorithm`: the ``diagnostics/`` logs, written
    when ``log_diagnostics`` is set. A family implements :meth:`label_fit` and :meth:`log_greedy_actions`."""

    labeler: Labeler | None
    log_diagnostics: bool

    def _newest_positions(self) -> np.ndarray:
        """Replay-buffer positions of the newest iteration, in time order."""
        raise NotImplementedError

    def label_fit(self) -> LabelFit | None:
        """How the greedy policy fits every label held (``None`` without labels); the policy is in eval mode."""
        raise NotImplementedError

    def log_greedy_actions(self) -> None:
        """Record what the greedy policy does on the newest iteration's states, under ``diagnostics/greedy_...``."""
        raise NotImplementedError

    def actions_differ(self, agent_actions: np.ndarray, labeler_actions: np.ndarray) -> np.ndarray:
        """Per state, whether the labeler's own choice differs from the agent's action (exact equality here)."""
        return np.asarray(agent_actions).reshape(-1) != np.asarray(labeler_actions).reshape(-1)

    def log_label_fit(self, after: str) -> None:
        """Record how the greedy policy fits the labels held, as ``diagnostics/<after>_agreement`` and so on."""
        if not self.log_diagnostics:
            return
        self.policy.set_training_mode(False)
        fit = self.label_fit()
        self.policy.set_training_mode(True)
        if fit is not None:
            for key, value in fit.as_dict(prefix=after).items():
                self.logger.record(f"diagnostics/{key}", value)

    def newest_observations(self) -> TensorObservations:
        """The newest iteration's observations of every env, normalised as the networks see them, as one batch."""
        assert self.replay_buffer is not None
        observations = observations_at(self.replay_buffer, self._newest_positions(), slice(None))
        if isinstance(observations, dict):
            flat: np.ndarray | dict[str, np.ndarray] = {
                key: value.reshape(-1, *value.shape[2:]) for key, value in observations.items()
            }
        else:
            flat = observations.reshape(-1, *observations.shape[2:])
        flat = self.replay_buffer._normalize_obs(flat, self._vec_normalize_env)
        # As the replay buffer's samples reach the networks (policy.obs_to_tensor would reject a Discrete (N, 1)).
        return obs_as_tensor(flat, self.device)

    def log_query_diagnostics(self, queries: Sequence[Query], corrections: Sequence[Correction]) -> None:
        """Record how many queried states were corrected and, where the labeler says, how often it disagrees."""
        if not self.log_diagnostics:
            return
        n_states = sum(len(query) for query in queries)
        n_corrected = sum(len(correction.actions) for correction in corrections)
        self.logger.record("diagnostics/corrected_share", n_corrected / max(n_states, 1))
        preferred = getattr(self.labeler, "preferred_actions", None)
        if preferred is None:
            return
        share = disagreement_share(
            [query.actions for query in queries], [preferred(query) for query in queries], differ=self.actions_differ
        )
        if share is not None:
            self.logger.record("diagnostics/labeler_disagreement", share)


__all__ = ["DiagnosticsLogging"]
