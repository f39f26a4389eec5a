"""The DQN family of the corrective loop: ICoPro and its discrete-action baselines.

:class:`CorrectiveDQN` is SB3's DQN with :class:`~sb3_icopro.common.corrective.base.CorrectiveAlgorithm`'s iteration
schedule, queries and labels. Subclasses differ only in what they do with the labels:
:meth:`CorrectiveDQN.propagation_loss` (and, for ICoPro, a finetune phase).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, ReplayBufferSamples, Schedule
from stable_baselines3.common.utils import LinearSchedule, get_parameters_by_name, polyak_update
from stable_baselines3.dqn.policies import CnnPolicy, DQNPolicy, MlpPolicy, MultiInputPolicy

from sb3_icopro.common.batching import BATCH_SIZE, TensorObservations, q_features, q_values_in_batches
from sb3_icopro.common.corrective.base import CorrectiveAlgorithm
from sb3_icopro.common.corrective.checks import REPLACED_TRAIN_FREQ, ReplacedKeywords, reject_replaced_keywords
from sb3_icopro.common.corrective.propagation import PropagationBatch
from sb3_icopro.common.diagnostics import LabelFit, action_log_names, action_shares, label_fit
from sb3_icopro.common.losses import td_loss, td_targets
from sb3_icopro.common.minatar_policies import MINATAR_POLICY_ALIASES
from sb3_icopro.common.policies import DUELING_POLICY_ALIASES
from sb3_icopro.common.query_selection import QuerySelection
from sb3_icopro.common.recorder import action_names_of
from sb3_icopro.common.segments import SegmentAlignment, SegmentCut
from sb3_icopro.labels.types import Labeler, LabelSink

REPLACED_DQN_KEYWORDS: ReplacedKeywords = {
    **REPLACED_TRAIN_FREQ,
    "target_update_interval": (
        "copies Q into the target network once per iteration, in train()",
        "steps_per_iteration (and tau for a soft copy)",
    ),
}
"""SB3 DQN keywords that the iteration schedule replaces (each must be left ``None``): why, and what to set instead."""


def reject_replaced_dqn_keywords(algorithm: str, given: dict[str, Any]) -> None:
    """Raise a ValueError naming the first of :data:`REPLACED_DQN_KEYWORDS` that ``given`` sets (not ``None``).

    :param algorithm: the class name, for the message
    :param given: keyword -> value, as passed by the user
    """
    reject_replaced_keywords(algorithm, given, REPLACED_DQN_KEYWORDS)


class CorrectiveDQN(CorrectiveAlgorithm, DQN):
    """A DQN that learns from corrective actions: the iteration schedule, queries, labeled buffer and saving.

    Each iteration collects ``steps_per_iteration`` env steps, then ``train()`` queries the labeler on segments of
    the newest steps, copies Q into the target network and runs the propagation phase: gradient steps over the
    recent transitions on the subclass's :meth:`propagation_loss`. Reference values below are those of the ICoPro
    paper's code.

    :param policy: the policy model (``MlpPolicy``, ``CnnPolicy``, ``MultiInputPolicy``, or their dueling
        variants ``DuelingMlpPolicy``, ``DuelingCnnPolicy``, ``DuelingMultiInputPolicy``, the reference's network)
    :param env: the environment; its reward is the proxy reward
    :param labeler: where corrections come from (also settable by :class:`~sb3_icopro.LabelerCallback`)
    :param label_store: where every answer is persisted (before it is used); e.g. a
        :class:`~sb3_icopro.labelers.store.LabelStore`. Never pickled with the model: pass it again on load
    :param learning_rate: Adam learning rate of the propagation phase (reference 1e-4)
    :param buffer_size: environment replay buffer size, in transitions
    :param learning_starts: env steps of uniformly random actions before the policy acts; training (and querying)
        starts with the first iteration that ends after them. 0 (default) queries after the first iteration
    :param batch_size: minibatch size of both phases and of the label term (reference 128)
    :param tau: coefficient of the once-per-iteration target update (1.0, a hard copy, as in the reference)
    :param gamma: discount factor (reference 0.99)
    :param train_freq: must be left ``None``: an iteration is ``steps_per_iteration`` steps
    :param target_update_interval: must be left ``None``: the target network is synchronised once per iteration
    :param gradient_steps: propagation minibatches per iteration; -1 (default, reference) makes one shuffled pass
        over the transitions of the last ``propagation_recent_iterations`` iterations; 0 is rejected
    :param replay_buffer_class: SB3 replay buffer class; by default
        :class:`~sb3_icopro.common.frame_buffer.FrameStackReplayBuffer` (each frame stored once) for images stacked
        by a ``VecFrameStack``, else SB3's choice: ``ReplayBuffer``, ``NStepReplayBuffer`` when ``n_steps > 1``,
        ``DictReplayBuffer`` for Dict observations. A class given here is used as given; an n-step buffer gets
        ``n_steps`` and ``gamma`` in its keyword arguments
    :param replay_buffer_kwargs: keyword arguments of the replay buffer
    :param optimize_memory_usage: SB3's memory-saving replay buffer (only with ``n_steps=1``)
    :param n_steps: n of the n-step TD term (reference 20); 1 keeps only the 1-step term
    :param exploration_fraction: fraction of training over which epsilon goes from initial to final
    :param exploration_initial_eps: initial epsilon (reference: 0.001 throughout)
    :param exploration_final_eps: final epsilon (reference 0.001)
    :param max_grad_norm: gradient-norm clip of both phases (reference 50)
    :param value_rescaling: learn rescaled returns ``h(Q)`` (:func:`~sb3_icopro.common.losses.value_rescale`, the
        transformed Bellman operator of Ape-X DQfD) instead of raw ones, so that a margin in units of Q means the
        same for small and large returns; off by default (the reference learns C51 over [-10, 10])
    :param steps_per_iteration: env steps collected per iteration, all envs together (reference: Atari 5000,
        highway 1000); must be a multiple of the number of envs. ``None`` (default): 1000, or half of a
        ``buffer_size`` under 2000 (rounded down to a multiple of the number of envs), set in ``_setup_model``
    :param segment_length: T, steps per query segment (reference: Atari 25, highway 10)
    :param segment_alignment: how an episode's steps within an iteration are cut into segments: ``"start"``
        (default) cuts from the episode's start, leaving out its last ``len % segment_length`` steps; ``"end"``
        cuts back from its end, so the steps just before a crash or a game over can be queried. See
        :func:`~sb3_icopro.common.segments.cut_segments`
    :param segment_cut: what becomes of an episode's steps left over from whole segments (an episode shorter than
        ``segment_length``, or the last ``len % segment_length`` steps): ``"partial"`` (default) queries them as one
        shorter segment, so tasks whose early episodes are short (MinAtar) get labels from the first iteration;
        ``"whole"`` leaves them out (the behaviour before issue 29, which the zoo configs of earlier tasks keep)
    :param queries_per_iteration: N_q, segments shown to the labeler per iteration (reference: Atari 20,
        highway 10); 0 trains from the labels already held
    :param query_selection: which of the newest iteration's segments are queried: ``"uniform"`` (default, the
        reference: drawn uniformly without replacement), a selector's name (``"uncertainty"``, ``"disagreement"``,
        ``"td_error"``, ``"novelty"``; ``"<name>+uniform"`` draws a quarter of the queries uniformly), or a
        :class:`~sb3_icopro.common.query_selection.QuerySelector`. See docs/icopro.md, "Query selection"
    :param max_labels: label budget: once the labeled buffer holds this many labels from queries, no more queries
        are made (the last batch is kept whole, so it may overshoot); ``None`` for no budget
    :param labeled_buffer_size: capacity of the labeled buffer (labels are never evicted)
    :param propagation_recent_iterations: the propagation phase uses the transitions of this many most recent
        iterations (reference: Atari 64, highway 100)
    :param log_diagnostics: log, every iteration, whether the labels stick (``diagnostics/`` keys: agreement of the
        greedy policy with the labels, the margin by which they win, the greedy actions on the newest iteration,
        how often the labeler disagrees with the agent; see docs/icopro.md), and write the logs once per iteration
    :param stats_window_size: window for rollout statistics
    :param tensorboard_log: TensorBoard log folder
    :param policy_kwargs: policy keyword arguments
    :param verbose: verbosity level
    :param seed: random seed
    :param device: ``cpu``, ``cuda`` or ``auto``
    :param _init_setup_model: build the networks now
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
        **DUELING_POLICY_ALIASES,
        **MINATAR_POLICY_ALIASES,
    }
    replaced_keywords: ClassVar[ReplacedKeywords] = REPLACED_DQN_KEYWORDS

    def __init__(
        self,
        policy: str | type[DQNPolicy],
        env: GymEnv | str,
        labeler: Labeler | None = None,
        label_store: LabelSink | None = None,
        learning_rate: float | Schedule = 1e-4,
        buffer_size: int = 100_000,
        learning_starts: int = 0,
        batch_size: int = 128,
        tau: float = 1.0,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] | None = None,
        gradient_steps: int = -1,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 20,
        target_update_interval: int | None = None,
        exploration_fraction: float = 0.1,
        exploration_initial_eps: float = 0.001,
        exploration_final_eps: float = 0.001,
        max_grad_norm: float = 50.0,
        value_rescaling: bool = False,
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
        reject_replaced_dqn_keywords(
            type(self).__name__, {"train_freq": train_freq, "target_update_interval": target_update_interval}
        )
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
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            exploration_fraction=exploration_fraction,
            exploration_initial_eps=exploration_initial_eps,
            exploration_final_eps=exploration_final_eps,
            max_grad_norm=max_grad_norm,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        del self.target_update_interval  # set by DQN, used by nothing here (the target is synced in train())
        self.value_rescaling = value_rescaling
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
        if _init_setup_model:
            self._setup_model()

    # -------------------------------------------------------------------------------------------------- set-up
    def _setup_model(self) -> None:
        self.__dict__.pop("target_update_interval", None)  # in models saved by sb3-icopro 0.1.0; used by nothing
        self._setup_corrective_model(lambda: OffPolicyAlgorithm._setup_model(self))
        # DQN's own set-up, without its check of target_update_interval (the target is synced once per iteration).
        self._create_aliases()
        self.batch_norm_stats = get_parameters_by_name(self.q_net, ["running_"])
        self.batch_norm_stats_target = get_parameters_by_name(self.q_net_target, ["running_"])
        self.exploration_schedule = LinearSchedule(
            self.exploration_initial_eps, self.exploration_final_eps, self.exploration_fraction
        )

    # ----------------------------------------------------------------------------------------------- collection
    def _on_step(self) -> None:
        # Unlike DQN, the target network is synchronised once per iteration, in train().
        self._n_calls += 1
        self.exploration_rate = self.exploration_schedule(self._current_progress_remaining)
        self.logger.record("rollout/exploration_rate", self.exploration_rate)

    # --------------------------------------------------------------------------------------------------- train
    def train(self, gradient_steps: int, batch_size: int = 128) -> None:
        """One iteration after collection: query, target sync, propagation."""
        self.start_iteration()
        self.query_labels()
        self.sync_target_network()
        self.propagation_phase()
        self.end_iteration()

    # diagnostics ---------------------------------------------------------------------------------------------
    def label_fit(self) -> LabelFit | None:
        """How the greedy policy argmax_a Q(s, a) fits every label held."""
        return label_fit(self.q_net, self.labeled_buffer, self._vec_normalize_env)

    def log_greedy_actions(self) -> None:
        """Record the share of each greedy action on the newest iteration's states (``diagnostics/greedy_<name>``)."""
        obs_tensor = self.newest_observations()
        self.policy.set_training_mode(False)
        greedy = q_values_in_batches(self.q_net, obs_tensor).argmax(axis=1)
        self.policy.set_training_mode(True)
        n_actions = int(self.action_space.n)  # type: ignore[attr-defined]
        names = action_log_names(n_actions, action_names_of(self.env) if self.env is not None else None)
        for name, share in zip(names, action_shares(greedy, n_actions), strict=True):
            self.logger.record(f"diagnostics/greedy_{name}", float(share))

    # what the query selectors read -------------------------------------------------------------------------
    def value_spread(self, observations: TensorObservations) -> np.ndarray:
        """Minus the gap between the greedy action's Q-value and the runner-up's: highest where they are closest
        (0 with a single action)."""
        q_values = q_values_in_batches(self.q_net, observations, BATCH_SIZE)
        if q_values.shape[1] < 2:
            return np.zeros(len(q_values))
        top_two = np.sort(q_values, axis=1)[:, -2:]
        return top_two[:, 0] - top_two[:, 1]

    def reference_disagreement(self, observations: TensorObservations) -> np.ndarray:
        """1.0 where the online and target networks' greedy actions differ, else 0.0."""
        online = q_values_in_batches(self.q_net, observations, BATCH_SIZE).argmax(axis=1)
        target = q_values_in_batches(self.q_net_target, observations, BATCH_SIZE).argmax(axis=1)
        return (online != target).astype(np.float64)

    def td_errors(self, samples: ReplayBufferSamples) -> th.Tensor:
        """``|r + gamma (1 - done) max_a Q_target(s', a) - Q(s, a)|`` (on rescaled values with ``value_rescaling``)."""
        q_taken = self.q_net(samples.observations).gather(1, samples.actions.long())
        target = td_targets(self.q_net_target(samples.next_observations), samples, self.gamma, self.value_rescaling)
        return (target - q_taken).abs().squeeze(1)

    def state_features(self, observations: TensorObservations) -> th.Tensor:
        """The Q-network's features (see :func:`~sb3_icopro.common.batching.q_features`)."""
        return q_features(self.q_net, observations)

    # target sync -------------------------------------------------------------------------------------------
    def sync_target_network(self) -> None:
        """Copy Q into the target network (``tau=1`` is the reference's hard copy)."""
        polyak_update(self.q_net.parameters(), self.q_net_target.parameters(), self.tau)
        polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)

    # propagation phase ---------------------------------------------------------------------------------------
    def propagation_phase(self) -> None:
        """Gradient steps over the recent transitions on :meth:`propagation_loss`."""
        self._update_learning_rate(self.policy.optimizer)
        logs: dict[str, list[float]] = {}
        for batch in self.propagation_minibatches():
            terms = self.propagation_loss(batch)
            if not terms:
                raise ValueError(f"{type(self).__name__}'s propagation phase has no loss term to minimise")
            loss = th.stack(list(terms.values())).sum()
            self._gradient_step(self.policy.optimizer, loss)
            for name, value in {**terms, "loss": loss}.items():
                logs.setdefault(name, []).append(value.item())
        self._n_updates += len(logs.get("loss", []))
        self.record_means(logs)

    def propagation_loss(self, batch: PropagationBatch) -> dict[str, th.Tensor]:
        """The loss terms of one propagation minibatch, by log name (summed for the gradient step)."""
        raise NotImplementedError

    def td_terms(self, batch: PropagationBatch, q_values: th.Tensor, zero_reward: bool = False) -> dict[str, th.Tensor]:
        """1-step TD loss and, with ``n_steps > 1``, the n-step TD loss from SB3's n-step buffer.

        :param batch: the minibatch
        :param q_values: Q(s, .) of the batch's observations under the online network
        :param zero_reward: learn from a reward of 0 instead of the proxy reward (PVP)
        """
        q_taken = q_values.gather(1, batch.samples.actions.long())
        samples = [batch.samples]
        if self.n_steps > 1:
            samples.append(batch.n_step_samples(self))
        names = ["td_loss", "td_n_step_loss"]
        terms = {}
        for name, sample in zip(names, samples, strict=False):
            if zero_reward:
                sample = sample._replace(rewards=th.zeros_like(sample.rewards))
            with th.no_grad():
                target = td_targets(self.q_net_target(sample.next_observations), sample, self.gamma, self.value_rescaling)
            terms[name] = td_loss(q_taken, target)
        return terms

    def _gradient_step(self, optimizer: th.optim.Optimizer, loss: th.Tensor) -> None:
        optimizer.zero_grad()
        loss.backward()
        th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
        optimizer.step()


__all__ = ["REPLACED_DQN_KEYWORDS", "CorrectiveDQN", "reject_replaced_dqn_keywords"]
