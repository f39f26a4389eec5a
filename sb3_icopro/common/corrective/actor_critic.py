"""The actor-critic family of the corrective loop, for continuous actions: what ICoProSAC and PVPTD3 share.

Labels hold action vectors in the env's own units, as the labeler gave them; SB3's actors, critics and replay
buffers work on actions scaled to [-1, 1], so labels are scaled when they are used. Distances between actions are
:func:`~sb3_icopro.common.losses.action_distance` on the scaled actions: shares of the action range.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch as th
from stable_baselines3.common.policies import BasePolicy, ContinuousCritic
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from sb3_icopro.common.batching import BATCH_SIZE, TensorObservations, actor_features, in_batches
from sb3_icopro.common.corrective.base import CorrectiveAlgorithm
from sb3_icopro.common.corrective.propagation import PropagationBatch
from sb3_icopro.common.diagnostics import LabelFit, action_label_fit
from sb3_icopro.common.losses import action_distance, td_targets


@dataclass
class LabelBatch:
    """Labels drawn from the labeled buffer, ready for the losses (actions scaled to [-1, 1]).

    :param observations: the labeled states, normalised as the networks see them
    :param label_actions: (N, action_dim) the labels
    :param agent_actions: (N, action_dim) the agent's actions there (the label where unknown)
    :param rejected: (N,) 1.0 where the agent's action was rejected (a correction with a known agent action)
    :param weights: (N,) the ``correction_share`` weights, or None
    """

    observations: th.Tensor | dict[str, th.Tensor]
    label_actions: th.Tensor
    agent_actions: th.Tensor
    rejected: th.Tensor
    weights: th.Tensor | None


class CorrectiveActorCritic(CorrectiveAlgorithm):
    """Mixin for SB3's SAC and TD3 (``class X(CorrectiveActorCritic, SAC)``): Box actions, labels as vectors.

    The subclass sets ``label_tolerance`` (a distance, a share of the action range) before ``_setup_model`` and
    implements :meth:`propagation_step` (its SB3 parent's update order); the query selectors' quantities
    (:class:`~sb3_icopro.common.query_selection.SelectionModel`) come from the actor and the twin critics.
    """

    label_tolerance: float
    actor: BasePolicy
    critic: ContinuousCritic
    critic_target: ContinuousCritic
    actor_target: BasePolicy  # TD3's; ICoProSAC (SAC has no target actor) overrides reference_actions

    def _check_hyperparameters(self) -> None:
        super()._check_hyperparameters()
        if not 0.0 <= self.label_tolerance <= 1.0:
            raise ValueError(f"label_tolerance must lie in [0, 1] (a share of the action range), got {self.label_tolerance}")

    # ------------------------------------------------------------------------------------------------ actions
    def stored_actions(self, positions: np.ndarray, env_index: int) -> np.ndarray:
        """The agent's actions at ``positions`` of env ``env_index`` in the env's units, ``(T, *action_shape)``."""
        assert self.replay_buffer is not None
        return self.policy.unscale_action(self.replay_buffer.actions[positions, env_index]).astype(np.float32)

    def scaled_actions(self, actions: np.ndarray) -> th.Tensor:
        """Actions in the env's units -> float tensor scaled to [-1, 1], on the model's device."""
        return th.as_tensor(self.policy.scale_action(np.asarray(actions)), dtype=th.float32, device=self.device)

    def deterministic_actions(self, observations: th.Tensor | dict[str, th.Tensor]) -> th.Tensor:
        """The policy's deterministic (mean, squashed) actions, scaled to [-1, 1], with gradients."""
        return self.policy._predict(observations, deterministic=True)

    def reference_actions(self, observations: th.Tensor | dict[str, th.Tensor]) -> th.Tensor:
        """The actions the ``"disagreement"`` query selector compares the actor's with, scaled to [-1, 1]: the
        target actor's (TD3); ICoProSAC overrides it with its pseudo-label actor's."""
        return self.actor_target(observations)

    def actions_differ(self, agent_actions: np.ndarray, labeler_actions: np.ndarray) -> np.ndarray:
        """Whether the labeler's own action is farther than ``label_tolerance`` from the agent's, per state."""
        distance = action_distance(self.scaled_actions(agent_actions), self.scaled_actions(labeler_actions))
        return (distance > self.label_tolerance).cpu().numpy()

    # ------------------------------------------------------------------------------------------------- labels
    def label_batch(self, indices: np.ndarray, correction_share: float | None = None) -> LabelBatch:
        """The labels at ``indices`` of the labeled buffer, scaled and weighted for the losses."""
        labels = self.labeled_buffer
        observations, _ = labels.get(indices, self._vec_normalize_env)
        label_actions = labels.actions[indices]  # type: ignore[attr-defined]
        agent_actions = labels.agent_actions[indices]  # type: ignore[attr-defined]
        known = np.isfinite(agent_actions).reshape(len(indices), -1).all(axis=1)
        agent_actions = np.where(known.reshape(-1, *([1] * (agent_actions.ndim - 1))), agent_actions, label_actions)
        rejected = known & (labels.is_correction[indices] == 1)  # type: ignore[attr-defined]
        return LabelBatch(
            observations,
            self.scaled_actions(label_actions),
            self.scaled_actions(agent_actions),
            th.as_tensor(rejected, dtype=th.float32, device=self.device),
            labels.balance_weights(indices, correction_share),
        )

    def min_q(self, observations: th.Tensor | dict[str, th.Tensor], actions: th.Tensor) -> th.Tensor:
        """(N, 1) the smallest of the critics' Q(s, a)."""
        return th.cat(self.critic(observations, actions), dim=1).min(dim=1, keepdim=True).values

    # ------------------------------------------------------------------------------ what the query selectors read
    def value_spread(self, observations: TensorObservations) -> np.ndarray:
        """The spread of the critics' values of the actor's deterministic action, ``max_i Q_i - min_i Q_i``."""

        def critics_spread(batch: TensorObservations) -> th.Tensor:
            values = th.cat(self.critic(batch, self.deterministic_actions(batch)), dim=1)
            return (values.max(dim=1).values - values.min(dim=1).values).reshape(-1)

        return in_batches(critics_spread, observations)

    def reference_disagreement(self, observations: TensorObservations) -> np.ndarray:
        """The distance (:func:`~sb3_icopro.common.losses.action_distance`, a share of the action range) between the
        actor's deterministic action and :meth:`reference_actions`."""

        def distance(batch: TensorObservations) -> th.Tensor:
            return action_distance(self.deterministic_actions(batch), self.reference_actions(batch))

        return in_batches(distance, observations)

    def td_errors(self, samples: ReplayBufferSamples) -> th.Tensor:
        """``|r + gamma (1 - done) min_i Q_target_i(s', mu(s')) - min_i Q_i(s, a)|``, with the actor's deterministic
        next action and no entropy bonus."""
        q_taken = self.min_q(samples.observations, samples.actions)
        next_actions = self.deterministic_actions(samples.next_observations)
        next_values = th.cat(self.critic_target(samples.next_observations, next_actions), dim=1)
        target = td_targets(next_values.min(dim=1, keepdim=True).values, samples, self.gamma)
        return (target - q_taken).abs().squeeze(1)

    def state_features(self, observations: TensorObservations) -> th.Tensor:
        """The actor's features (see :func:`~sb3_icopro.common.batching.actor_features`)."""
        return actor_features(self.actor, observations)

    # ------------------------------------------------------------------------------------------- diagnostics
    def label_fit(self) -> LabelFit | None:
        """How the deterministic policy fits every label held (see
        :func:`~sb3_icopro.common.diagnostics.action_label_fit`), in batches of ``BATCH_SIZE`` labels."""
        n = len(self.labeled_buffer)
        if n == 0:
            return None
        parts: list[tuple[th.Tensor, th.Tensor, th.Tensor]] = []
        with th.no_grad():
            for start in range(0, n, BATCH_SIZE):
                batch = self.label_batch(np.arange(start, min(start + BATCH_SIZE, n)))
                actions = self.deterministic_actions(batch.observations)
                q_label = self.min_q(batch.observations, batch.label_actions)
                q_agent = self.min_q(batch.observations, batch.agent_actions)
                parts.append(
                    (
                        action_distance(actions, batch.label_actions),
                        action_distance(actions, batch.agent_actions),
                        (q_label - q_agent).reshape(-1),
                    )
                )
        to_label, to_agent, q_margins = (th.cat(values).cpu().numpy() for values in zip(*parts, strict=True))
        is_correction = self.labeled_buffer.is_correction[:n] == 1  # type: ignore[attr-defined]
        return action_label_fit(to_label, to_agent, is_correction, self.label_tolerance, q_margins)

    def log_greedy_actions(self) -> None:
        """Record the mean and spread of each coordinate of the deterministic action on the newest iteration's
        states, in the env's units (``diagnostics/greedy_mean_<i>``, ``diagnostics/greedy_std_<i>``)."""
        observations = self.newest_observations()
        self.policy.set_training_mode(False)
        actions = in_batches(self.deterministic_actions, observations)
        self.policy.set_training_mode(True)
        actions = self.policy.unscale_action(actions.reshape(len(actions), -1))
        for index, (mean, std) in enumerate(zip(actions.mean(axis=0), actions.std(axis=0), strict=True)):
            self.logger.record(f"diagnostics/greedy_mean_{index}", float(mean))
            self.logger.record(f"diagnostics/greedy_std_{index}", float(std))

    # ------------------------------------------------------------------------------------- propagation phase
    def propagation_optimizers(self) -> list[th.optim.Optimizer]:
        """The optimizers whose learning rate follows the schedule: the actor's and the critics'."""
        return [self.actor.optimizer, self.critic.optimizer]

    def propagation_phase(self) -> None:
        """Gradient steps over the recent transitions, one :meth:`propagation_step` per minibatch."""
        self._update_learning_rate(self.propagation_optimizers())
        logs: dict[str, list[float]] = {}
        for batch in self.propagation_minibatches():
            self._n_updates += 1
            for name, value in self.propagation_step(batch).items():
                logs.setdefault(name, []).append(value)
        self.record_means(logs)

    def propagation_step(self, batch: PropagationBatch) -> dict[str, float]:
        """One minibatch's gradient steps (critics, actor, targets, as the SB3 parent orders them).

        :return: each loss term's value, by log name
        """
        raise NotImplementedError

    # ------------------------------------------------------------------------------------------------- steps
    @staticmethod
    def optimizer_step(optimizers: list[th.optim.Optimizer], loss: th.Tensor) -> None:
        """One gradient step of ``loss`` with each of ``optimizers``."""
        for optimizer in optimizers:
            optimizer.zero_grad()
        loss.backward()
        for optimizer in optimizers:
            optimizer.step()


__all__ = ["CorrectiveActorCritic", "LabelBatch"]
