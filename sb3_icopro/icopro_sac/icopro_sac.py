"""ICoProSAC: ICoPro's phases for continuous actions, on SB3's SAC (see docs/icopro.md, "Continuous actions")."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.type_aliases import GymEnv, ReplayBufferSamples, Schedule
from stable_baselines3.common.utils import get_parameters_by_name, polyak_update
from stable_baselines3.sac.policies import Actor, SACPolicy
from torch.nn import functional as F

from sb3_icopro.common.corrective.actor_critic import CorrectiveActorCritic, LabelBatch
from sb3_icopro.common.corrective.checks import reject_replaced_keywords
from sb3_icopro.common.corrective.finetune import FinetunePhase, FinetuneStep
from sb3_icopro.common.corrective.propagation import PropagationBatch
from sb3_icopro.common.losses import action_distance, actor_label_loss, critic_margin_loss, unsquashed_label_loss
from sb3_icopro.common.query_selection import QuerySelection
from sb3_icopro.common.segments import SegmentAlignment, SegmentCut
from sb3_icopro.labels.types import Labeler, LabelSink

LABEL_LOSS_SPACES = ("squashed", "unsquashed")


class ICoProSAC(FinetunePhase, CorrectiveActorCritic, SAC):
    """ICoPro for continuous actions: a SAC that learns from a proxy reward and a labeler's corrective actions.

    Each iteration collects ``steps_per_iteration`` env steps, then ``train()`` runs ICoPro's phases in order: query
    the labeler on segments of the newest steps; finetune on the labels alone (the actor towards the labeled
    actions, the critics so that a label beats the rejected agent action by a margin); copy the actor into the
    pseudo-label actor; propagate: SAC's losses on the proxy reward plus the label terms and pseudo-label terms
    (the pseudo-label actor's action, the continuous a^TGT), with weights ``label_weight`` and
    ``pseudo_label_weight``. ``use_td=False`` is the "labels only" variant.

    The iteration, query and label parameters are those of
    :class:`~sb3_icopro.common.corrective.dqn.CorrectiveDQN`; the SAC parameters are SB3's, except ``train_freq``
    (must be left ``None``: an iteration is ``steps_per_iteration`` steps) and ``gradient_steps`` (-1, default:
    one shuffled pass over the transitions of the last ``propagation_recent_iterations`` iterations).

    :param policy: the policy model (``MlpPolicy``, ``CnnPolicy``, ``MultiInputPolicy``)
    :param env: the environment, with a Box action space; its reward is the proxy reward
    :param labeler: where corrections come from; each corrective action is a vector in the env's units
    :param label_store: where every answer is persisted before it is used (never pickled with the model)
    :param use_finetune: run the finetune phase (False: the "without finetune" ablation)
    :param finetune_target_accuracy: the finetune phase stops once this (weighted) share of the labels is fitted:
        the actor's deterministic action lies within ``label_tolerance`` of the label (ICoPro's reference 0.98)
    :param finetune_max_epochs: with the ``"reference"`` schedule, the most epochs over every label. Lower than
        ICoPro's 6000: a regression to labels that contradict each other (a noisy labeler) may never reach the target
    :param finetune_learning_rate: Adam learning rate of the finetune phase, state reset each phase (SAC's 3e-4)
    :param finetune_schedule: ``"reference"`` (default) or ``"incremental"``, as ICoPro's
        (:class:`~sb3_icopro.icopro.ICoPro`)
    :param finetune_max_passes: with the ``"incremental"`` schedule, the most passes over the new labels
    :param finetune_new_share: with the ``"incremental"`` schedule, the share of each minibatch given to new labels
    :param finetune_patience: stop after this many passes (epochs) without a better training accuracy (None: never)
    :param label_weight: w_L, weight of the label terms (actor and critic) in the propagation phase (ICoPro's 0.5)
    :param pseudo_label_weight: w_T, weight of the pseudo-label terms (ICoPro's 0.5)
    :param use_pseudo_labels: include the pseudo-label terms (False: the "without a^TGT" ablation)
    :param use_td: include SAC's losses (False: the "labels only" variant, no proxy reward)
    :param margin: the critics' margin, in units of Q, between a label and an agent action at the opposite corner
        of the action box; it shrinks linearly with the distance (see :meth:`critic_label_terms`)
    :param label_tolerance: the distance (a share of the action range, in [0, 1]) within which an action counts as
        the label's, for the finetune accuracy and the diagnostics
    :param correction_share: the share of the label losses' weight that goes to corrections (as in ICoPro);
        None: every label weighs the same
    :param label_loss_space: where the actor's label terms measure the error: ``"unsquashed"`` (default), on its
        Gaussian mean before the tanh (:func:`~sb3_icopro.common.losses.unsquashed_label_loss`), whose gradient does
        not vanish where the actor saturates, or ``"squashed"``, on its deterministic action
        (:func:`~sb3_icopro.common.losses.actor_label_loss`), whose gradient vanishes where the actor saturates
    :param actor_q_normalization: None, or alpha: SAC's actor loss is divided by the batch's mean ``|Q(s, pi(s))|``
        (detached) and multiplied by alpha, as TD3+BC (Fujimoto and Gu, 2021) weighs its Q term against its
        behaviour-cloning term (alpha 2.5 there), so that the label terms keep their weight however large the
        proxy's values grow
    :param label_dimension_weights: weight of each action dimension's squared error in the actor's label terms
        (None: all 1), for actions whose dimensions need different precision (e.g. a steering to be matched more
        closely than a throttle)
    :param _init_setup_model: build the networks now
    """

    policy: SACPolicy
    actor: Actor
    pseudo_label_actor: Actor

    def __init__(
        self,
        policy: str | type[SACPolicy],
        env: GymEnv | str,
        labeler: Labeler | None = None,
        label_store: LabelSink | None = None,
        use_finetune: bool = True,
        finetune_target_accuracy: float = 0.98,
        finetune_max_epochs: int = 1000,
        finetune_learning_rate: float = 3e-4,
        finetune_schedule: str = "reference",
        finetune_max_passes: int = 20,
        finetune_new_share: float = 0.5,
        finetune_patience: int | None = None,
        label_weight: float = 0.5,
        pseudo_label_weight: float = 0.5,
        use_pseudo_labels: bool = True,
        use_td: bool = True,
        margin: float = 0.5,
        label_tolerance: float = 0.05,
        correction_share: float | None = None,
        label_loss_space: str = "unsquashed",
        actor_q_normalization: float | None = None,
        label_dimension_weights: Sequence[float] | None = None,
        learning_rate: float | Schedule = 3e-4,
        buffer_size: int = 100_000,
        learning_starts: int = 0,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] | None = None,
        gradient_steps: int = -1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        ent_coef: str | float = "auto",
        target_update_interval: int = 1,
        target_entropy: str | float = "auto",
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        use_sde_at_warmup: bool = False,
        steps_per_iteration: int | None = None,
        segment_length: int = 10,
        segment_alignment: SegmentAlignment = "start",
        segment_cut: SegmentCut = "partial",
        queries_per_iteration: int = 10,
        query_selection: QuerySelection = "uniform",
        max_labels: int | None = None,
        labeled_buffer_size: int = 100_000,
        propagation_recent_iterations: int = 100,
        log_diagnostics: bool = True,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        reject_replaced_keywords(type(self).__name__, {"train_freq": train_freq}, self.replaced_keywords)
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=1,  # replaced by the iteration length in _setup_model, once n_envs is known
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            ent_coef=ent_coef,
            target_update_interval=target_update_interval,
            target_entropy=target_entropy,
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            use_sde_at_warmup=use_sde_at_warmup,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        self._init_corrective(
            labeler=labeler,
            label_store=label_store,
            replay_buffer_class=replay_buffer_class,
            buffer_size=buffer_size,
            steps_per_iteration=steps_per_iteration,
            segment_length=segment_length,
            segment_alignment=segment_alignment,
            segment_cut=segment_cut,
            queries_per_iteration=queries_per_iteration,
            query_selection=query_selection,
            max_labels=max_labels,
            labeled_buffer_size=labeled_buffer_size,
            propagation_recent_iterations=propagation_recent_iterations,
            log_diagnostics=log_diagnostics,
        )
        self._init_icopro_phases(
            use_finetune=use_finetune,
            finetune_target_accuracy=finetune_target_accuracy,
            finetune_max_epochs=finetune_max_epochs,
            finetune_learning_rate=finetune_learning_rate,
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
        self.label_tolerance = label_tolerance
        self.label_loss_space = label_loss_space
        self.actor_q_normalization = actor_q_normalization
        self.label_dimension_weights = None if label_dimension_weights is None else tuple(map(float, label_dimension_weights))
        if _init_setup_model:
            self._setup_model()

    # -------------------------------------------------------------------------------------------------- set-up
    def _check_hyperparameters(self) -> None:
        super()._check_hyperparameters()
        if self.label_loss_space not in LABEL_LOSS_SPACES:
            raise ValueError(f"label_loss_space must be one of {LABEL_LOSS_SPACES}, got {self.label_loss_space!r}")
        if self.actor_q_normalization is not None and self.actor_q_normalization <= 0:
            raise ValueError(f"actor_q_normalization must be None or > 0, got {self.actor_q_normalization}")
        weights = self.label_dimension_weights
        if weights is not None:
            n_dimensions = int(np.prod(self.action_space.shape or ()))
            if len(weights) != n_dimensions or not all(np.isfinite(w) and w >= 0 for w in weights) or sum(weights) == 0:
                raise ValueError(
                    f"label_dimension_weights must hold {n_dimensions} finite weights >= 0, not all 0 (one per action "
                    f"dimension), got {weights}"
                )

    def _setup_model(self) -> None:
        self._setup_corrective_model(lambda: SAC._setup_model(self))
        # The continuous a^TGT comes from a copy of the actor taken after the finetune phase (SAC has no target actor).
        self.pseudo_label_actor = self.policy.make_actor()
        self.pseudo_label_actor.set_training_mode(False)
        self.pseudo_label_actor.requires_grad_(False)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "pseudo_label_actor"]  # a copy of the actor, made again each iteration

    # --------------------------------------------------------------------------------------------------- train
    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        """One ICoPro iteration after collection: query, finetune, pseudo-label actor sync, propagation."""
        self.start_iteration()
        self.query_labels()
        if self.use_finetune:
            self.finetune_phase()
            self.log_label_fit("finetune")
        self.sync_pseudo_label_actor()
        self.propagation_phase()
        self.end_iteration()

    # finetune phase ----------------------------------------------------------------------------------------
    def finetune_parameters(self) -> list[th.nn.Parameter]:
        """The actor's and the critics' parameters (each once: they may share a features extractor)."""
        return list({id(p): p for p in [*self.actor.parameters(), *self.critic.parameters()]}.values())

    def finetune_step(self, indices: np.ndarray) -> FinetuneStep:
        """The actor's label terms and the critics' margin loss on the labels at ``indices``; a label is fitted where
        the actor's deterministic action lies within ``label_tolerance`` of it."""
        batch = self.label_batch(indices, self.correction_share)
        actor_loss, actions = self.actor_label_terms(batch.observations, batch.label_actions, batch.weights)
        loss = actor_loss + self.critic_label_terms(batch)
        fitted = (action_distance(actions, batch.label_actions) <= self.label_tolerance).float()
        return FinetuneStep(loss, fitted, batch.weights)

    def finetune_gradient_step(self, optimizer: th.optim.Optimizer, loss: th.Tensor) -> None:
        """A plain gradient step, as SAC's."""
        self.optimizer_step([optimizer], loss)

    # target sync -------------------------------------------------------------------------------------------
    def reference_actions(self, observations: th.Tensor | dict[str, th.Tensor]) -> th.Tensor:
        """The pseudo-label actor's deterministic actions (the copy taken after the last finetune phase), scaled:
        what the ``"disagreement"`` query selector compares the actor's with, as ICoPro's compares Q with its target."""
        return self.pseudo_label_actor(observations, deterministic=True)

    def sync_pseudo_label_actor(self) -> None:
        """Copy the actor into the pseudo-label actor (the analogue of ICoPro's copy of Q into its target network)."""
        polyak_update(self.actor.parameters(), self.pseudo_label_actor.parameters(), 1.0)
        actor_stats = get_parameters_by_name(self.actor, ["running_"])
        polyak_update(actor_stats, get_parameters_by_name(self.pseudo_label_actor, ["running_"]), 1.0)

    # propagation phase: SAC's losses on the proxy reward, label and pseudo-label terms ---------------------------
    def propagation_optimizers(self) -> list[th.optim.Optimizer]:
        """The actor's, the critics' and, when it is learned, the entropy coefficient's optimizers."""
        optimizers = super().propagation_optimizers()
        if self.ent_coef_optimizer is not None:
            optimizers.append(self.ent_coef_optimizer)
        return optimizers

    def propagation_step(self, batch: PropagationBatch) -> dict[str, float]:
        """One minibatch: the entropy coefficient, then the critics, then the actor (SAC's order), then the target.

        :return: each loss term's value, by log name
        """
        observations = batch.samples.observations
        labels = None
        if self.label_weight > 0 and len(self.labeled_buffer) > 0:
            labels = self.label_batch(self.labeled_buffer.sample_indices(self.batch_size), self.correction_share)
        pseudo_labels = self.pseudo_labels(batch) if self.use_pseudo_labels and self.pseudo_label_weight > 0 else None
        critic_terms: dict[str, th.Tensor] = {}
        actor_terms: dict[str, th.Tensor] = {}
        logs: dict[str, float] = {}
        if self.use_td:
            if self.use_sde:
                self.actor.reset_noise()
            actions_pi, log_prob = self.actor.action_log_prob(observations)
            log_prob = log_prob.reshape(-1, 1)
            ent_coef = self.entropy_coefficient_step(log_prob, logs)
            critic_terms["critic_loss"] = self.sac_critic_loss(batch, ent_coef)
        if labels is not None:
            critic_terms["label_margin_loss"] = self.label_weight * self.critic_label_terms(labels)
        if pseudo_labels is not None:
            taken = batch.samples.actions
            critic_terms["pseudo_label_margin_loss"] = self.pseudo_label_weight * critic_margin_loss(
                self.critic(observations, pseudo_labels),
                self.critic(observations, taken),
                self.margin * action_distance(pseudo_labels, taken),
            )
        if critic_terms:
            self.optimizer_step([self.critic.optimizer], th.stack(list(critic_terms.values())).sum())
        if self.use_td:
            q_values = self.min_q(observations, actions_pi)
            actor_loss = (ent_coef * log_prob - q_values).mean()
            if self.actor_q_normalization is not None:
                q_scale = q_values.abs().mean().detach().clamp(min=1e-6)
                actor_loss = actor_loss * self.actor_q_normalization / q_scale
                logs["actor_q_scale"] = q_scale.item()
            actor_terms["actor_loss"] = actor_loss
        if labels is not None:
            label_loss, _ = self.actor_label_terms(labels.observations, labels.label_actions, labels.weights)
            actor_terms["label_action_loss"] = self.label_weight * label_loss
        if pseudo_labels is not None:
            pseudo_label_loss, _ = self.actor_label_terms(observations, pseudo_labels)
            actor_terms["pseudo_label_action_loss"] = self.pseudo_label_weight * pseudo_label_loss
        self.optimizer_step([self.actor.optimizer], th.stack(list(actor_terms.values())).sum())
        if self._n_updates % self.target_update_interval == 0:
            polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
            polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
        return {**logs, **{name: value.item() for name, value in {**critic_terms, **actor_terms}.items()}}

    # ------------------------------------------------------------------------------------------------- terms
    def actor_label_terms(
        self,
        observations: th.Tensor | dict[str, th.Tensor],
        label_actions: th.Tensor,
        weights: th.Tensor | None = None,
    ) -> tuple[th.Tensor, th.Tensor]:
        """The actor's loss towards ``label_actions`` (scaled), measured as ``label_loss_space`` says, and its
        deterministic actions there (scaled, with gradients).

        :return: (loss, actions)
        """
        dimension_weights = None
        if self.label_dimension_weights is not None:
            dimension_weights = th.as_tensor(self.label_dimension_weights, dtype=label_actions.dtype, device=self.device)
        if self.label_loss_space == "unsquashed":
            mean_actions, _, _ = self.actor.get_action_dist_params(observations)
            loss = unsquashed_label_loss(mean_actions, label_actions, weights, dimension_weights=dimension_weights)
            return loss, th.tanh(mean_actions)
        actions = self.deterministic_actions(observations)
        return actor_label_loss(actions, label_actions, weights, dimension_weights), actions

    def critic_label_terms(self, labels: LabelBatch) -> th.Tensor:
        """The critics' margin loss on labels: Q(s, a^L) >= Q(s, a_agent) + margin * distance(a^L, a_agent), on
        corrections only ("all good" labels have no rejected action)."""
        margins = self.margin * action_distance(labels.label_actions, labels.agent_actions) * labels.rejected
        return critic_margin_loss(
            self.critic(labels.observations, labels.label_actions),
            self.critic(labels.observations, labels.agent_actions),
            margins,
            labels.weights,
        )

    def pseudo_labels(self, batch: PropagationBatch) -> th.Tensor:
        """The continuous a^TGT: the pseudo-label actor's deterministic action; a labeled transition's stored label
        replaces it. (N, action_dim), scaled to [-1, 1]."""
        with th.no_grad():
            pseudo_labels = self.pseudo_label_actor(batch.samples.observations, deterministic=True)
        stored = self.labeled_buffer.label_actions_at(batch.positions, batch.env_indices)
        has_label = np.isfinite(stored).reshape(len(stored), -1).all(axis=1)
        if not has_label.any():
            return pseudo_labels
        stored_scaled = self.scaled_actions(np.nan_to_num(stored)).reshape(pseudo_labels.shape)
        return th.where(th.as_tensor(has_label, device=self.device).reshape(-1, 1), stored_scaled, pseudo_labels)

    def entropy_coefficient_step(self, log_prob: th.Tensor, logs: dict[str, float]) -> th.Tensor:
        """SAC's entropy coefficient, and its own gradient step when it is learned (as in ``SAC.train``)."""
        if self.ent_coef_optimizer is None or self.log_ent_coef is None:
            logs["ent_coef"] = self.ent_coef_tensor.item()
            return self.ent_coef_tensor
        ent_coef = th.exp(self.log_ent_coef.detach())
        assert isinstance(self.target_entropy, float)
        ent_coef_loss = -(self.log_ent_coef * (log_prob + self.target_entropy).detach()).mean()
        self.optimizer_step([self.ent_coef_optimizer], ent_coef_loss)
        logs["ent_coef"], logs["ent_coef_loss"] = ent_coef.item(), ent_coef_loss.item()
        return ent_coef

    def sac_critic_loss(self, batch: PropagationBatch, ent_coef: th.Tensor) -> th.Tensor:
        """SAC's soft TD loss on the proxy reward (the n-step return with ``n_steps > 1``)."""
        samples: ReplayBufferSamples = batch.n_step_samples(self) if self.n_steps > 1 else batch.samples
        discounts = samples.discounts if samples.discounts is not None else self.gamma
        with th.no_grad():
            next_actions, next_log_prob = self.actor.action_log_prob(samples.next_observations)
            next_q_values = th.cat(self.critic_target(samples.next_observations, next_actions), dim=1)
            next_q_values = next_q_values.min(dim=1, keepdim=True).values - ent_coef * next_log_prob.reshape(-1, 1)
            target_q_values = samples.rewards + (1 - samples.dones) * discounts * next_q_values
        current_q_values = self.critic(samples.observations, samples.actions)
        return 0.5 * th.stack([F.mse_loss(current_q, target_q_values) for current_q in current_q_values]).sum()
