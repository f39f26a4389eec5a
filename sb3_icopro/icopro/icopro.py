"""ICoPro: reinforcement learning from imperfect corrective actions and proxy rewards (Jiang et al., ICLR 2025)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.dqn.policies import DQNPolicy

from sb3_icopro.common.corrective.dqn import CorrectiveDQN
from sb3_icopro.common.corrective.finetune import FinetunePhase, FinetuneStep
from sb3_icopro.common.corrective.propagation import PropagationBatch
from sb3_icopro.common.losses import large_margin_loss

# The finetune learning rate each schedule was measured with when none is given (docs/results/cost.md): the
# reference's 1e-4; 1e-3 for the incremental schedule, whose few updates must each count.
FINETUNE_LEARNING_RATES = {"reference": 1e-4, "incremental": 1e-3}


class ICoPro(FinetunePhase, CorrectiveDQN):
    """ICoPro: a DQN that learns from a proxy reward and a labeler's corrective actions.

    Each iteration collects ``steps_per_iteration`` env steps, then ``train()`` runs the paper's phases in order:
    query the labeler on segments of the newest steps, finetune Q on the labels (large-margin loss), copy Q into
    the target network, and propagate: TD on the proxy reward plus margin losses on labels and on the target
    network's own greedy actions (pseudo-labels).

    Paper: https://arxiv.org/abs/2410.05782. Reference values below are those of the paper's code (C51 agent).
    The iteration, query, buffer and DQN parameters are those of
    :class:`~sb3_icopro.common.corrective.dqn.CorrectiveDQN` (``steps_per_iteration``, ``segment_length``,
    ``queries_per_iteration``, ``max_labels``, ``propagation_recent_iterations``, ``n_steps``, ...).

    :param policy: the policy model (``MlpPolicy``, ``CnnPolicy``, ``MultiInputPolicy``)
    :param env: the environment; its reward is the proxy reward the agent sees
    :param use_finetune: run the finetune phase (False: the "without finetune" ablation)
    :param finetune_target_accuracy: the finetune phase stops after the pass whose training accuracy on its labels
        reaches this (reference 0.98)
    :param finetune_max_epochs: with the ``"reference"`` schedule, the most epochs over every label (reference 6000)
    :param finetune_learning_rate: Adam learning rate of the finetune phase, state reset each phase; None (default):
        the schedule's, 1e-4 (the reference's) for ``"reference"``, 1e-3 for ``"incremental"``, whose few updates
        must each count
    :param finetune_schedule: ``"reference"`` (default): the paper's code, epochs over every label until the
        accuracy target or ``finetune_max_epochs``. ``"incremental"``: each minibatch holds new labels (up to
        ``finetune_new_share`` of it, every new label once a pass) and older labels drawn at random, for at most
        ``finetune_max_passes`` passes over the new labels; a phase without new labels makes no update (see
        :mod:`~sb3_icopro.common.corrective.finetune`; docs/icopro.md, "The finetune phase's cost")
    :param finetune_max_passes: with the ``"incremental"`` schedule, the most passes over the new labels
    :param finetune_new_share: with the ``"incremental"`` schedule, the share of each minibatch given to new labels
    :param finetune_patience: stop after this many passes (epochs) without a better training accuracy; None
        (default, reference): only the accuracy target and the pass cap stop it
    :param label_weight: w_L, weight of the margin loss on labels in the propagation phase (reference 0.5)
    :param pseudo_label_weight: w_T, weight of the margin loss on pseudo-labels (reference 0.5)
    :param use_pseudo_labels: include the pseudo-label term (False: the "without a^TGT" ablation)
    :param use_td: include the TD terms (False: behaviour cloning with the margin loss, the "labels only" variant)
    :param margin: the large-margin gap, in units of Q. The reference uses 0.05 on C51's [-10, 10] support
        (0.25% of the value range); with expected Q and rewards in [-1, 1], values span about +-1/(1-gamma) = +-100,
        so 0.5 keeps that proportion
    :param correction_share: the share of the label losses' weight (finetune, and the propagation's label term)
        that goes to corrections, the rest to "all good" labels; the finetune phase's accuracy is weighted the same
        way. None (default, reference): every label weighs the same, so where most segments are "all good" the
        agent's own actions make up most of the labels
    :param _init_setup_model: build the networks now
    :param kwargs: the parameters of :class:`~sb3_icopro.common.corrective.dqn.CorrectiveDQN`
    """

    def __init__(
        self,
        policy: str | type[DQNPolicy],
        env: GymEnv | str,
        use_finetune: bool = True,
        finetune_target_accuracy: float = 0.98,
        finetune_max_epochs: int = 6000,
        finetune_learning_rate: float | None = None,
        finetune_schedule: str = "reference",
        finetune_max_passes: int = 20,
        finetune_new_share: float = 0.5,
        finetune_patience: int | None = None,
        label_weight: float = 0.5,
        pseudo_label_weight: float = 0.5,
        use_pseudo_labels: bool = True,
        use_td: bool = True,
        margin: float = 0.5,
        correction_share: float | None = None,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        super().__init__(policy, env, _init_setup_model=False, **kwargs)
        self._init_icopro_phases(
            use_finetune=use_finetune,
            finetune_target_accuracy=finetune_target_accuracy,
            finetune_max_epochs=finetune_max_epochs,
            finetune_learning_rate=FINETUNE_LEARNING_RATES.get(finetune_schedule, 1e-4)
            if finetune_learning_rate is None
            else finetune_learning_rate,
            finetune_schedule=finetune_schedule,
            finetune_max_passes=finetune_max_passes,
            finetune_new_share=finetune_new_share,
            finetune_patience=finetune_patience,
            label_weight=label_weight,
            pseudo_label_weight=pseudo_label_weight,
            use_pseudo_labels=use_pseudo_labels,
            use_td=use_td,
            margin=margin,
            correction_share=correction_share,
        )
        if _init_setup_model:
            self._setup_model()

    def train(self, gradient_steps: int, batch_size: int = 128) -> None:
        """One ICoPro iteration after collection: query, finetune, target sync, propagation."""
        self.start_iteration()
        self.query_labels()
        if self.use_finetune:
            self.finetune_phase()
            self.log_label_fit("finetune")
        self.sync_target_network()
        self.propagation_phase()
        self.end_iteration()

    # finetune phase ----------------------------------------------------------------------------------------
    def finetune_parameters(self) -> list[th.nn.Parameter]:
        """Q's parameters."""
        return list(self.q_net.parameters())

    def finetune_step(self, indices: np.ndarray) -> FinetuneStep:
        """The large-margin loss on the labels at ``indices``; a label is fitted where it is Q's greedy action."""
        labels = self.labeled_buffer
        observations, label_actions = labels.get(indices, self._vec_normalize_env)
        weights = labels.balance_weights(indices, self.correction_share)
        q_values = self.q_net(observations)
        loss = large_margin_loss(q_values, label_actions, self.margin, weights)
        return FinetuneStep(loss, (q_values.argmax(dim=1) == label_actions).float(), weights)

    def finetune_gradient_step(self, optimizer: th.optim.Optimizer, loss: th.Tensor) -> None:
        """A gradient step clipped to ``max_grad_norm``, as in the propagation phase."""
        self._gradient_step(optimizer, loss)

    # propagation phase ---------------------------------------------------------------------------------------
    def propagation_loss(self, batch: PropagationBatch) -> dict[str, th.Tensor]:
        """TD (1-step and n-step) + w_L * margin(labels) + w_T * margin(pseudo-labels)."""
        q_values = self.q_net(batch.samples.observations)
        terms: dict[str, th.Tensor] = {}
        if self.use_td:
            terms.update(self.td_terms(batch, q_values))
        if self.label_weight > 0 and len(self.labeled_buffer) > 0:
            terms["label_margin_loss"] = self.label_weight * self.label_margin_loss()
        if self.use_pseudo_labels and self.pseudo_label_weight > 0:
            pseudo_labels = self.pseudo_labels(batch)
            terms["pseudo_label_margin_loss"] = self.pseudo_label_weight * large_margin_loss(
                q_values, pseudo_labels, self.margin
            )
        return terms

    def label_margin_loss(self) -> th.Tensor:
        """The large-margin loss on ``batch_size`` labels drawn with replacement from the labeled buffer (weighted by
        ``correction_share`` when set)."""
        labels = self.labeled_buffer
        indices = labels.sample_indices(self.batch_size)
        observations, label_actions = labels.get(indices, self._vec_normalize_env)
        weights = labels.balance_weights(indices, self.correction_share)
        return large_margin_loss(self.q_net(observations), label_actions, self.margin, weights)

    def pseudo_labels(self, batch: PropagationBatch) -> th.Tensor:
        """a^TGT = argmax_a Q_target(s, a); a labeled transition's stored label replaces it."""
        with th.no_grad():
            pseudo_labels = self.q_net_target(batch.samples.observations).argmax(dim=1)
        stored = self.labeled_buffer.label_actions_at(batch.positions, batch.env_indices)
        stored_tensor = th.as_tensor(stored, device=self.device)
        return th.where(stored_tensor >= 0, stored_tensor, pseudo_labels)
