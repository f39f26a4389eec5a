"""The loop ICoPro and its baselines share: a DQN that collects iterations, queries a labeler, keeps the labels.

Subclasses differ only in what they do with the labels: :meth:`CorrectiveDQN.propagation_loss` (and, for ICoPro,
a finetune phase).
"""

from __future__ import annotations

import io
import pathlib
import warnings
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import (
    GymEnv,
    MaybeCallback,
    ReplayBufferSamples,
    RolloutReturn,
    Schedule,
    TrainFreq,
    TrainFrequencyUnit,
)
from stable_baselines3.common.utils import LinearSchedule, get_parameters_by_name, polyak_update
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.dqn.policies import CnnPolicy, DQNPolicy, MlpPolicy, MultiInputPolicy
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

from sb3_icopro.common.diagnostics import action_log_names, action_shares, disagreement_share, label_fit, q_values_in_batches
from sb3_icopro.common.frame_buffer import FrameStackReplayBuffer, frame_stack_of
from sb3_icopro.common.labeled_buffer import LabelBufferFullError, LabeledBuffer
from sb3_icopro.common.losses import td_loss, td_targets
from sb3_icopro.common.policies import DUELING_POLICY_ALIASES
from sb3_icopro.common.query_selection import QuerySelection, QuerySelector, SegmentSelection, make_selector, select_segments
from sb3_icopro.common.recorder import IterationRecorder, action_names_of, display_action_names
from sb3_icopro.common.replay import observations_at, transitions_at
from sb3_icopro.common.segments import SEGMENT_ALIGNMENTS, Segment, SegmentAlignment, cut_segments
from sb3_icopro.labelers.base import Correction, Labeler, LabelSink, Query, validate_corrections

SelfCorrectiveDQN = TypeVar("SelfCorrectiveDQN", bound="CorrectiveDQN")

LABELED_BUFFER_ENTRY = "labeled_buffer.npz"

DEFAULT_STEPS_PER_ITERATION = 1000
"""Env steps per iteration when ``steps_per_iteration`` is not given (and the replay buffer holds two of them)."""

REPLACED_DQN_KEYWORDS = {
    "train_freq": ("trains once per iteration of `steps_per_iteration` env steps", "steps_per_iteration"),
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
    for name, (reason, instead) in REPLACED_DQN_KEYWORDS.items():
        if given.get(name) is not None:
            raise ValueError(f"{algorithm} {reason}: set {instead} instead of {name} (got {name}={given[name]!r})")


def default_steps_per_iteration(buffer_size: int, n_envs: int) -> int:
    """:data:`DEFAULT_STEPS_PER_ITERATION`, or half the replay buffer when it is smaller than two such iterations,
    rounded down to whole steps of every env.

    :param buffer_size: the replay buffer's size, in transitions
    :param n_envs: the number of envs
    :raises ValueError: when the buffer cannot hold two steps of each env
    """
    per_env = min(DEFAULT_STEPS_PER_ITERATION, buffer_size // 2) // n_envs
    if per_env < 1:
        raise ValueError(
            f"buffer_size ({buffer_size}) is too small for {n_envs} envs: it must hold at least two steps of each "
            f"(buffer_size >= {2 * n_envs})"
        )
    return per_env * n_envs


@dataclass
class PropagationBatch:
    """One propagation minibatch: SB3's 1-step samples and where they are in the replay buffer.

    :param samples: the 1-step transitions
    :param positions: (N,) their replay-buffer positions
    :param env_indices: (N,) their env columns
    """

    samples: ReplayBufferSamples
    positions: np.ndarray
    env_indices: np.ndarray

    def n_step_samples(self, model: CorrectiveDQN) -> ReplayBufferSamples:
        """The n-step view of the same transitions (the model's replay buffer must be an NStepReplayBuffer)."""
        assert model.replay_buffer is not None
        return transitions_at(model.replay_buffer, self.positions, self.env_indices, model._vec_normalize_env, n_step=True)


class CorrectiveDQN(DQN):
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
    :param steps_per_iteration: env steps collected per iteration, all envs together (reference: Atari 5000,
        highway 1000); must be a multiple of the number of envs. ``None`` (default): 1000, or half of a
        ``buffer_size`` under 2000 (rounded down to a multiple of the number of envs), set in ``_setup_model``
    :param segment_length: T, steps per query segment (reference: Atari 25, highway 10)
    :param segment_alignment: how an episode's steps within an iteration are cut into segments: ``"start"``
        (default, sb3-icopro 0.1's cut) cuts from the episode's start, leaving out its last ``len % segment_length``
        steps; ``"end"`` cuts back from its end, so the steps just before a crash or a game over can be queried
        (better on highway, worse on CartPole with a noisy labeler: docs/results.md). See
        :func:`~sb3_icopro.common.segments.cut_segments`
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
    }
    labeled_buffer: LabeledBuffer
    query_selector: QuerySelector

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
        steps_per_iteration: int | None = None,
        segment_length: int = 10,
        segment_alignment: SegmentAlignment = "start",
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
        self.labeler = labeler
        self.label_store = label_store
        # Saved with the model, so that load() chooses the buffer again only where the user did not choose it.
        self._auto_replay_buffer = replay_buffer_class is None
        if steps_per_iteration is None:
            # Without an env (load() restores the saved value), n_envs is not known yet.
            n_envs = self.n_envs if self.env is not None else 1
            steps_per_iteration = default_steps_per_iteration(buffer_size, n_envs)
        self.steps_per_iteration = steps_per_iteration
        self.segment_length = segment_length
        self.segment_alignment = segment_alignment
        self.queries_per_iteration = queries_per_iteration
        self.query_selection = query_selection
        self.max_labels = max_labels
        self.labeled_buffer_size = labeled_buffer_size
        self.propagation_recent_iterations = propagation_recent_iterations
        self.log_diagnostics = log_diagnostics
        # Iterations whose train() has run, and labels obtained from queries (not those given up front).
        self.iteration = 0
        self.n_queried_labels = 0
        if _init_setup_model:
            self._setup_model()

    # -------------------------------------------------------------------------------------------------- set-up
    def _check_hyperparameters(self) -> None:
        n_envs = self.n_envs
        checks = [
            (self.steps_per_iteration >= 1, f"steps_per_iteration must be >= 1, got {self.steps_per_iteration}"),
            (
                self.steps_per_iteration % n_envs == 0,
                f"steps_per_iteration ({self.steps_per_iteration}) must be a multiple of the number of envs ({n_envs})",
            ),
            (self.segment_length >= 1, f"segment_length must be >= 1, got {self.segment_length}"),
            (
                self.segment_length <= self.steps_per_iteration // n_envs,
                f"segment_length ({self.segment_length}) is longer than an iteration's steps per env "
                f"({self.steps_per_iteration // n_envs}): lower segment_length or raise steps_per_iteration",
            ),
            (
                self.segment_alignment in SEGMENT_ALIGNMENTS,
                f"segment_alignment must be one of {SEGMENT_ALIGNMENTS}, got {self.segment_alignment!r}",
            ),
            (self.queries_per_iteration >= 0, f"queries_per_iteration must be >= 0, got {self.queries_per_iteration}"),
            (
                isinstance(self.query_selection, str | QuerySelector),
                f"query_selection must be a selector's name or a QuerySelector, got {self.query_selection!r}",
            ),
            (
                self.gradient_steps == -1 or self.gradient_steps >= 1,
                f"gradient_steps must be -1 (one pass over recent transitions) or >= 1, got {self.gradient_steps}",
            ),
            (
                self.buffer_size // n_envs > self.steps_per_iteration // n_envs,
                f"buffer_size ({self.buffer_size}) must exceed steps_per_iteration ({self.steps_per_iteration}): "
                f"raise buffer_size, or lower steps_per_iteration (e.g. to "
                f"{default_steps_per_iteration(self.buffer_size, n_envs)}, its default for this buffer)",
            ),
            (self.n_steps >= 1, f"n_steps must be >= 1, got {self.n_steps}"),
            (
                not (isinstance(self.observation_space, spaces.Dict) and self.n_steps > 1),
                "SB3 has no n-step replay buffer for Dict observations: use n_steps=1 with MultiInputPolicy",
            ),
            (self.propagation_recent_iterations >= 1, "propagation_recent_iterations must be >= 1"),
            (self.max_labels is None or self.max_labels >= 0, "max_labels must be None or >= 0"),
            (
                self.replay_buffer_class is None or not issubclass(self.replay_buffer_class, HerReplayBuffer),
                f"{type(self).__name__} does not support HerReplayBuffer",
            ),
            (
                self.n_steps == 1
                or self.replay_buffer_class is None
                or issubclass(self.replay_buffer_class, NStepReplayBuffer),
                f"n_steps={self.n_steps} needs an NStepReplayBuffer, got {getattr(self.replay_buffer_class, '__name__', '')}",
            ),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(message)

    def _setup_model(self) -> None:
        self._check_hyperparameters()
        self.query_selector = make_selector(self.query_selection)
        self._choose_replay_buffer()
        self.train_freq = TrainFreq(self.steps_per_iteration // self.n_envs, TrainFrequencyUnit.STEP)  # type: ignore[assignment]
        self.__dict__.pop("target_update_interval", None)  # in models saved by sb3-icopro 0.1.0; used by nothing
        with warnings.catch_warnings():
            # SB3 warns that a buffer it did not choose gets no n_steps: _choose_replay_buffer has given it them.
            warnings.filterwarnings("ignore", message=r"`n_steps=\d+` is ignored because a custom `replay_buffer_class`")
            OffPolicyAlgorithm._setup_model(self)
        # DQN's own set-up, without its check of target_update_interval (the target is synced once per iteration).
        self._create_aliases()
        self.batch_norm_stats = get_parameters_by_name(self.q_net, ["running_"])
        self.batch_norm_stats_target = get_parameters_by_name(self.q_net_target, ["running_"])
        self.exploration_schedule = LinearSchedule(
            self.exploration_initial_eps, self.exploration_final_eps, self.exploration_fraction
        )
        assert self.replay_buffer is not None
        self.labeled_buffer = LabeledBuffer(
            self.labeled_buffer_size,
            self.observation_space,
            self.action_space,  # type: ignore[arg-type]
            device=self.device,
        )
        self.labeled_buffer.attach_env_buffer(self.replay_buffer.buffer_size, self.n_envs)
        self._recorder = IterationRecorder(record_frames=False)

    def _choose_replay_buffer(self) -> None:
        """The user's buffer class if given; else a frame buffer for a ``VecFrameStack`` of images; else SB3's choice.

        An n-step buffer gets ``n_steps`` and ``gamma`` in ``replay_buffer_kwargs`` (SB3 gives them only to a buffer
        it chose itself). After ``load()`` without an env, a frame buffer chosen before is kept.
        """
        kwargs = self.replay_buffer_kwargs
        if self._auto_replay_buffer:
            stack = frame_stack_of(self.env, self.observation_space) if self.env is not None else None
            if stack is not None:
                self.replay_buffer_class = FrameStackReplayBuffer
                kwargs.update(n_stack=stack[0], channels_order=stack[1])
            elif self.env is not None or self.replay_buffer_class is not FrameStackReplayBuffer:
                self.replay_buffer_class = None  # SB3 chooses (again, after load()) from n_steps and the spaces
                for key in ("n_stack", "channels_order"):
                    kwargs.pop(key, None)
        if self.replay_buffer_class is not None and issubclass(self.replay_buffer_class, NStepReplayBuffer):
            for name, value in (("n_steps", self.n_steps), ("gamma", self.gamma)):
                if kwargs.setdefault(name, value) != value:
                    raise ValueError(
                        f"replay_buffer_kwargs has {name}={kwargs[name]}, the model {name}={value}: give it once, "
                        f"as {type(self).__name__}'s {name}"
                    )

    # ----------------------------------------------------------------------------------------------- collection
    def _on_step(self) -> None:
        # Unlike DQN, the target network is synchronised once per iteration, in train().
        self._n_calls += 1
        self.exploration_rate = self.exploration_schedule(self._current_progress_remaining)
        self.logger.record("rollout/exploration_rate", self.exploration_rate)

    def collect_rollouts(
        self,
        env: VecEnv,
        callback: BaseCallback,
        train_freq: TrainFreq,
        replay_buffer: ReplayBuffer,
        action_noise: Any = None,
        learning_starts: int = 0,
        log_interval: int | None = None,
    ) -> RolloutReturn:
        self._recorder.record_frames = bool(self.labeler is not None and self.labeler.needs_frames)
        self._recorder.start_iteration(env)
        return super().collect_rollouts(env, callback, train_freq, replay_buffer, action_noise, learning_starts, log_interval)

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        # The slot is about to be overwritten: labels linked to its old transition lose the link, not the label.
        self.labeled_buffer.forget_env_position(replay_buffer.pos)
        self._recorder.record_step(replay_buffer.pos, infos, self.env)  # type: ignore[arg-type]
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)

    # --------------------------------------------------------------------------------------------------- train
    def train(self, gradient_steps: int, batch_size: int = 128) -> None:
        """One iteration after collection: query, target sync, propagation."""
        self.start_iteration()
        self.query_labels()
        self.sync_target_network()
        self.propagation_phase()
        self.end_iteration()

    def start_iteration(self) -> None:
        self.policy.set_training_mode(True)
        self.iteration += 1
        self.logger.record("train/iteration", self.iteration)

    def end_iteration(self) -> None:
        """Log how the labels fit after the propagation phase and what the greedy policy now does; write the logs."""
        if not self.log_diagnostics:
            return
        self.log_label_fit("propagation")
        self.log_greedy_actions()
        self.dump_logs()

    # diagnostics ---------------------------------------------------------------------------------------------
    def log_label_fit(self, after: str) -> None:
        """Record how the greedy policy fits the labels held, as ``diagnostics/<after>_agreement`` and so on."""
        if not self.log_diagnostics:
            return
        self.policy.set_training_mode(False)
        fit = label_fit(self.q_net, self.labeled_buffer, self._vec_normalize_env)
        self.policy.set_training_mode(True)
        if fit is not None:
            for key, value in fit.as_dict(prefix=after).items():
                self.logger.record(f"diagnostics/{key}", value)

    def log_greedy_actions(self) -> None:
        """Record the share of each greedy action on the newest iteration's states (``diagnostics/greedy_<name>``)."""
        assert self.replay_buffer is not None
        positions = self._newest_positions()
        observations = self._raw_observations(positions, slice(None))
        if isinstance(observations, dict):
            flat: np.ndarray | dict[str, np.ndarray] = {
                key: value.reshape(-1, *value.shape[2:]) for key, value in observations.items()
            }
        else:
            flat = observations.reshape(-1, *observations.shape[2:])
        flat = self.replay_buffer._normalize_obs(flat, self._vec_normalize_env)  # type: ignore[arg-type]
        obs_tensor, _ = self.policy.obs_to_tensor(flat)
        self.policy.set_training_mode(False)
        greedy = q_values_in_batches(self.q_net, obs_tensor).argmax(axis=1)
        self.policy.set_training_mode(True)
        n_actions = int(self.action_space.n)  # type: ignore[attr-defined]
        names = action_log_names(n_actions, action_names_of(self.env) if self.env is not None else None)
        for name, share in zip(names, action_shares(greedy, n_actions), strict=True):
            self.logger.record(f"diagnostics/greedy_{name}", float(share))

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
        share = disagreement_share([query.actions for query in queries], [preferred(query) for query in queries])
        if share is not None:
            self.logger.record("diagnostics/labeler_disagreement", share)

    # query ---------------------------------------------------------------------------------------------------
    def query_labels(self) -> int:
        """Show segments of the newest iteration to the labeler and store its answers.

        :return: how many labels were added
        """
        self.logger.record("labels/total", len(self.labeled_buffer))
        self.logger.record("labels/this_iteration", 0)
        if self.queries_per_iteration == 0 or self.label_budget_spent:
            return 0
        if self.labeler is None:
            raise RuntimeError(
                f"{type(self).__name__} has no labeler: pass labeler=..., use LabelerCallback(labeler), "
                "or set queries_per_iteration=0 to train from the labels already held"
            )
        selection = self.select_segments()
        queries = selection.annotate(self.make_queries(selection.pairs))
        if not queries:
            return 0
        for key, value in selection.log_values().items():
            self.logger.record(key, value)
        corrections = self.labeler.label(queries)
        validate_corrections(queries, corrections, int(self.action_space.n))  # type: ignore[attr-defined]
        if self.label_store is not None:
            self.label_store.record(queries, corrections, labeler_name=self.labeler.name)
        added = self.store_corrections(queries, corrections)
        self.log_query_diagnostics(queries, corrections)
        self.logger.record("labels/total", len(self.labeled_buffer))
        self.logger.record("labels/this_iteration", added)
        self.logger.record("labels/corrections", self.labeled_buffer.n_corrections)
        self.logger.record("labels/all_good_segments", sum(correction.all_good for correction in corrections))
        self.logger.record("labels/skipped_segments", sum(correction.skipped for correction in corrections))
        return added

    @property
    def label_budget_spent(self) -> bool:
        return self.max_labels is not None and self.n_queried_labels >= self.max_labels

    def _newest_positions(self) -> np.ndarray:
        """Replay-buffer positions of the newest iteration, in time order."""
        assert self.replay_buffer is not None and isinstance(self.train_freq, TrainFreq)
        steps = self.train_freq.frequency
        return (self.replay_buffer.pos - steps + np.arange(steps)) % self.replay_buffer.buffer_size

    def candidate_segments(self) -> list[Segment]:
        """The newest iteration's segments that could be queried, env by env, in time order."""
        assert self.replay_buffer is not None
        positions = self._newest_positions()
        return cut_segments(positions, self.replay_buffer.dones[positions], self.segment_length, align=self.segment_alignment)

    def select_segments(self) -> SegmentSelection:
        """Choose ``queries_per_iteration`` of the candidate segments with the ``query_selection`` selector."""
        segments = self.candidate_segments()
        self.policy.set_training_mode(False)
        try:
            return select_segments(self.query_selector, self, segments, min(self.queries_per_iteration, len(segments)))
        finally:
            self.policy.set_training_mode(True)

    def make_queries(self, segments: Sequence[tuple[int, Segment]]) -> list[Query]:
        """Build the queries for (segment index, segment) pairs from the replay buffer and the recorder.

        Their observations are those the replay buffer stores: before a ``VecNormalize``'s normalisation (what a
        labeler and a person understand), which the network gets when the labels are sampled.
        """
        assert self.replay_buffer is not None
        buffer = self.replay_buffer
        action_names = display_action_names(self.env) if self.env is not None else None
        queries = []
        for segment_index, segment in segments:
            positions, env_index = segment.positions, segment.env_index
            queries.append(
                Query(
                    observations=self._raw_observations(positions, env_index),
                    actions=buffer.actions[positions, env_index, 0].astype(np.int64),
                    rewards=buffer.rewards[positions, env_index].copy(),
                    infos=self._recorder.infos(positions, env_index),
                    iteration=self.iteration,
                    segment_index=segment_index,
                    buffer_positions=positions.copy(),
                    env_index=env_index,
                    frames=self._recorder.frames(positions, env_index),
                    action_names=action_names,
                    n_actions=int(self.action_space.n),  # type: ignore[attr-defined]
                )
            )
        return queries

    def _raw_observations(self, positions: np.ndarray, env_index: int | slice) -> np.ndarray | dict[str, np.ndarray]:
        assert self.replay_buffer is not None
        return observations_at(self.replay_buffer, positions, env_index)

    def store_corrections(self, queries: Sequence[Query], corrections: Sequence[Correction]) -> int:
        """Put validated answers into the labeled buffer, all or nothing.

        A correction labels the chosen states with the corrective action; "all good" labels every state of the
        segment with the agent's own action; a skipped answer adds nothing.

        :return: the number of labels added
        """
        batches = []
        for query, correction in zip(queries, corrections, strict=True):
            if correction.skipped:
                continue
            if correction.all_good:
                steps = np.arange(len(query))
                label_actions = query.actions.copy()
            else:
                steps = np.array(sorted(correction.actions), dtype=np.int64)
                label_actions = np.array([correction.actions[int(step)] for step in steps], dtype=np.int64)
            batches.append((query, correction, steps, label_actions))
        n_new = sum(len(steps) for _, _, steps, _ in batches)
        if len(self.labeled_buffer) + n_new > self.labeled_buffer.capacity:
            raise LabelBufferFullError(
                f"{n_new} new labels do not fit in the labeled buffer ({len(self.labeled_buffer)} of "
                f"{self.labeled_buffer.capacity} used); raise labeled_buffer_size"
            )
        for query, correction, steps, label_actions in batches:
            positions = query.buffer_positions[steps]
            self.labeled_buffer.add(
                self._raw_observations(positions, query.env_index),
                label_actions,
                agent_actions=query.actions[steps],
                is_correction=np.full(len(steps), not correction.all_good),
                iteration=query.iteration,
                segment=query.segment_index,
                steps=steps,
                env_positions=positions,
                env_index=query.env_index,
            )
        self.n_queried_labels += n_new
        return n_new

    # target sync -------------------------------------------------------------------------------------------
    def sync_target_network(self) -> None:
        """Copy Q into the target network (``tau=1`` is the reference's hard copy)."""
        polyak_update(self.q_net.parameters(), self.q_net_target.parameters(), self.tau)
        polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)

    # propagation phase ---------------------------------------------------------------------------------------
    def _recent_transitions(self) -> tuple[np.ndarray, np.ndarray]:
        """(positions, env indices) of every transition of the last ``propagation_recent_iterations`` iterations."""
        assert self.replay_buffer is not None and isinstance(self.train_freq, TrainFreq)
        buffer = self.replay_buffer
        stored = buffer.buffer_size if buffer.full else buffer.pos
        # The slot at `pos` is the oldest once the buffer is full, and not a valid transition with optimize_memory.
        count = min(self.propagation_recent_iterations * self.train_freq.frequency, stored, buffer.buffer_size - 1)
        positions = (buffer.pos - count + np.arange(count)) % buffer.buffer_size
        return np.repeat(positions, self.n_envs), np.tile(np.arange(self.n_envs), count)

    def _propagation_batches(self) -> list[np.ndarray]:
        """Index batches into the recent transitions: one shuffled pass, or ``gradient_steps`` batches."""
        positions, _ = self._recent_transitions()
        n_transitions = len(positions)
        n_batches = -(-n_transitions // self.batch_size) if self.gradient_steps == -1 else self.gradient_steps
        n_passes = -(-n_batches * self.batch_size // n_transitions)
        order = np.concatenate([np.random.permutation(n_transitions) for _ in range(n_passes)])
        return [order[i * self.batch_size : (i + 1) * self.batch_size] for i in range(n_batches)]

    def propagation_phase(self) -> None:
        """Gradient steps over the recent transitions on :meth:`propagation_loss`."""
        assert self.replay_buffer is not None
        self._update_learning_rate(self.policy.optimizer)
        positions, env_indices = self._recent_transitions()
        logs: dict[str, list[float]] = {}
        for batch in self._propagation_batches():
            batch = batch[np.argsort(env_indices[batch], kind="stable")]
            batch_positions, batch_envs = positions[batch], env_indices[batch]
            samples = transitions_at(self.replay_buffer, batch_positions, batch_envs, self._vec_normalize_env)
            terms = self.propagation_loss(PropagationBatch(samples, batch_positions, batch_envs))
            if not terms:
                raise ValueError(f"{type(self).__name__}'s propagation phase has no loss term to minimise")
            loss = th.stack(list(terms.values())).sum()
            self._gradient_step(self.policy.optimizer, loss)
            for name, value in {**terms, "loss": loss}.items():
                logs.setdefault(name, []).append(value.item())
        self._n_updates += len(logs.get("loss", []))
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for name, values in logs.items():
            self.logger.record(f"train/{name}", float(np.mean(values)))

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
                target = td_targets(self.q_net_target(sample.next_observations), sample, self.gamma)
            terms[name] = td_loss(q_taken, target)
        return terms

    def _gradient_step(self, optimizer: th.optim.Optimizer, loss: th.Tensor) -> None:
        optimizer.zero_grad()
        loss.backward()
        th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
        optimizer.step()

    # -------------------------------------------------------------------------------------------------- learning
    def learn(
        self: SelfCorrectiveDQN,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfCorrectiveDQN:
        super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name or type(self).__name__,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
        if self.labeler is not None:
            self.labeler.training_ended()  # e.g. the web labeler's page says the run has finished
        return self

    # ------------------------------------------------------------------------------------------ saving, loading
    def _excluded_save_params(self) -> list[str]:
        # The labeler is never pickled; labels are saved as .npz beside SB3's entries.
        # The selector is rebuilt from query_selection (saved) by _setup_model.
        return [*super()._excluded_save_params(), "labeler", "label_store", "labeled_buffer", "_recorder", "query_selector"]

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Any = None,
        include: Any = None,
    ) -> None:
        """Save the model as SB3 does, plus the labeled buffer (``labeled_buffer.npz`` inside the zip)."""
        super().save(path, exclude=exclude, include=include)
        if isinstance(path, str | pathlib.Path):
            path = pathlib.Path(path)
            if path.suffix == "":
                path = path.with_suffix(".zip")
        else:
            path.seek(0)
        with zipfile.ZipFile(path, mode="a") as archive:
            archive.writestr(LABELED_BUFFER_ENTRY, self.labeled_buffer.to_bytes())

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfCorrectiveDQN],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfCorrectiveDQN:
        """Load a model saved by :meth:`save`, labels included. Pass ``labeler=...`` to keep querying."""
        reject_replaced_dqn_keywords(cls.__name__, kwargs)
        model = super().load(path, env, device, custom_objects, print_system_info, force_reset, **kwargs)
        if isinstance(path, str | pathlib.Path):
            path = pathlib.Path(path)
            if not path.exists() and path.suffix == "":
                path = path.with_suffix(".zip")
        else:
            path.seek(0)
        with zipfile.ZipFile(path) as archive:
            if LABELED_BUFFER_ENTRY in archive.namelist():
                model.labeled_buffer.load_bytes(archive.read(LABELED_BUFFER_ENTRY), source=f"{path}:{LABELED_BUFFER_ENTRY}")
        # The labels' links point into a replay buffer that was not loaded: load_replay_buffer() restores them.
        return model

    def save_labeled_buffer(self, path: str | pathlib.Path) -> None:
        """Save the labels alone as ``.npz`` (atomic write, no pickle)."""
        self.labeled_buffer.save(path)

    def load_labeled_buffer(self, path: str | pathlib.Path) -> None:
        """Append the labels of an ``.npz`` file saved by :meth:`save_labeled_buffer` to those held."""
        self.labeled_buffer.load(path)

    def load_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase, truncate_last_traj: bool = True) -> None:
        """Load SB3's pickled replay buffer and relink the labels to their transitions in it."""
        super().load_replay_buffer(path, truncate_last_traj)
        assert self.replay_buffer is not None
        self.labeled_buffer.attach_env_buffer(self.replay_buffer.buffer_size, self.n_envs)
