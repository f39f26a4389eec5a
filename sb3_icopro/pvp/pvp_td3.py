"""PVP for continuous actions on TD3, as its authors use it for continuous control (Peng et al., NeurIPS 2023)."""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.type_aliases import GymEnv, ReplayBufferSamples, Schedule
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.td3.policies import Actor, TD3Policy
from torch.nn import functional as F

from sb3_icopro.common.corrective.actor_critic import CorrectiveActorCritic, LabelBatch
from sb3_icopro.common.corrective.checks import reject_replaced_keywords
from sb3_icopro.common.corrective.propagation import PropagationBatch
from sb3_icopro.common.losses import proxy_value_loss
from sb3_icopro.common.query_selection import QuerySelection
from sb3_icopro.common.segments import SegmentAlignment, SegmentCut
from sb3_icopro.labels.types import Labeler, LabelSink


class PVPTD3(CorrectiveActorCritic, TD3):
    """Proxy value propagation on TD3: labels set proxy values, TD with zero reward spreads them; no env reward.

    On labels drawn from the labeled buffer, each critic's Q(s, a^L) is pushed to +1 and, on a correction, its
    Q(s, a_agent) for the rejected agent action to -1 (MSE); every transition gets TD3's TD learning with reward 0.
    The actor follows TD3 (delayed, maximising the first critic). No finetune phase. The iteration and query
    parameters are those of :class:`~sb3_icopro.common.corrective.dqn.CorrectiveDQN`, the others TD3's
    (``train_freq`` must be left ``None``; ``gradient_steps=-1``: one pass over the recent transitions).

    :param policy: the policy model (``MlpPolicy``, ``CnnPolicy``, ``MultiInputPolicy``)
    :param env: the environment, with a Box action space (its reward is ignored)
    :param labeler: where corrections come from; each corrective action is a vector in the env's units
    :param label_store: where every answer is persisted before it is used (never pickled with the model)
    :param proxy_value_weight: weight of the proxy-value (MSE) term beside the TD term (Peng et al.: 1)
    :param label_tolerance: the distance (a share of the action range) within which an action counts as the
        label's, for the diagnostics
    :param learning_rate: Adam learning rate of the actor and the critics (Peng et al.'s 1e-4)
    :param action_noise: TD3's exploration noise; give one (e.g. ``NormalActionNoise``): without it the critics
        only see the actor's own actions
    :param _init_setup_model: build the networks now
    """

    policy: TD3Policy
    actor: Actor
    actor_target: Actor

    def __init__(
        self,
        policy: str | type[TD3Policy],
        env: GymEnv | str,
        labeler: Labeler | None = None,
        label_store: LabelSink | None = None,
        proxy_value_weight: float = 1.0,
        label_tolerance: float = 0.05,
        learning_rate: float | Schedule = 1e-4,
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
        policy_delay: int = 2,
        target_policy_noise: float = 0.2,
        target_noise_clip: float = 0.5,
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
            policy_delay=policy_delay,
            target_policy_noise=target_policy_noise,
            target_noise_clip=target_noise_clip,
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
        self.proxy_value_weight = proxy_value_weight
        self.label_tolerance = label_tolerance
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        self._setup_corrective_model(lambda: TD3._setup_model(self))

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        """One iteration after collection: query, then propagation (no finetune phase, no separate target sync)."""
        self.start_iteration()
        self.query_labels()
        self.propagation_phase()
        self.end_iteration()

    def propagation_step(self, batch: PropagationBatch) -> dict[str, float]:
        """One minibatch: the critics (TD with reward 0, proxy values on labels), then, every ``policy_delay``
        steps, the actor and the targets (as in ``TD3.train``).

        :return: each loss term's value, by log name
        """
        terms = {"td_loss": self.zero_reward_td_loss(batch)}
        if self.proxy_value_weight > 0 and len(self.labeled_buffer) > 0:
            labels = self.label_batch(self.labeled_buffer.sample_indices(self.batch_size))
            terms["proxy_value_loss"] = self.proxy_value_weight * self.proxy_value_terms(labels)
        self.optimizer_step([self.critic.optimizer], th.stack(list(terms.values())).sum())
        logs = {name: value.item() for name, value in terms.items()}
        if self._n_updates % self.policy_delay == 0:
            observations = batch.samples.observations
            actor_loss = -self.critic.q1_forward(observations, self.actor(observations)).mean()
            self.optimizer_step([self.actor.optimizer], actor_loss)
            logs["actor_loss"] = actor_loss.item()
            polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
            polyak_update(self.actor.parameters(), self.actor_target.parameters(), self.tau)
            polyak_update(self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0)
            polyak_update(self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0)
        return logs

    def zero_reward_td_loss(self, batch: PropagationBatch) -> th.Tensor:
        """TD3's TD loss (clipped double Q, target policy smoothing) with every reward replaced by 0."""
        samples: ReplayBufferSamples = batch.n_step_samples(self) if self.n_steps > 1 else batch.samples
        discounts = samples.discounts if samples.discounts is not None else self.gamma
        with th.no_grad():
            noise = samples.actions.clone().normal_(0, self.target_policy_noise)
            noise = noise.clamp(-self.target_noise_clip, self.target_noise_clip)
            next_actions = (self.actor_target(samples.next_observations) + noise).clamp(-1, 1)
            next_q_values = th.cat(self.critic_target(samples.next_observations, next_actions), dim=1)
            target_q_values = (1 - samples.dones) * discounts * next_q_values.min(dim=1, keepdim=True).values
        current_q_values = self.critic(samples.observations, samples.actions)
        return th.stack([F.mse_loss(current_q, target_q_values) for current_q in current_q_values]).sum()

    def proxy_value_terms(self, labels: LabelBatch) -> th.Tensor:
        """PVP's proxy-value loss, averaged over the critics: Q(s, a^L) -> +1, Q(s, a_agent) -> -1 on corrections."""
        q_labels = self.critic(labels.observations, labels.label_actions)
        q_agents = self.critic(labels.observations, labels.agent_actions)
        losses = [
            proxy_value_loss(q_label.reshape(-1), q_agent.reshape(-1), labels.rejected)
            for q_label, q_agent in zip(q_labels, q_agents, strict=True)
        ]
        return th.stack(losses).mean()
