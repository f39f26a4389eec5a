"""What every corrective algorithm shares, whatever its action space: the iteration schedule, queries, labels, saving.

:class:`CorrectiveAlgorithm` is a mixin for an SB3 off-policy algorithm (``class X(CorrectiveAlgorithm, DQN)``,
``class Y(CorrectiveAlgorithm, SAC)``). Each iteration collects ``steps_per_iteration`` env steps; then the
subclass's ``train()`` queries the labeler on segments of the newest steps (:meth:`CorrectiveAlgorithm.query_labels`)
and learns from the labels over the recent transitions (:meth:`CorrectiveAlgorithm.propagation_minibatches`).
The DQN side is :class:`~sb3_icopro.common.corrective_dqn.CorrectiveDQN`, the continuous-action side
:class:`~sb3_icopro.common.corrective_actor_critic.CorrectiveActorCritic`.
"""

from __future__ import annotations

import io
import pathlib
import warnings
import zipfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.type_aliases import (
    GymEnv,
    MaybeCallback,
    ReplayBufferSamples,
    RolloutReturn,
    TrainFreq,
    TrainFrequencyUnit,
)
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

from sb3_icopro.common.diagnostics import LabelFit, disagreement_share
from sb3_icopro.common.frame_buffer import FrameStackReplayBuffer, frame_stack_of
from sb3_icopro.common.labeled_buffer import LabelBufferFullError, LabeledBuffer
from sb3_icopro.common.query_selection import QuerySelection, QuerySelector, SegmentSelection, make_selector, select_segments
from sb3_icopro.common.recorder import IterationRecorder, display_action_names
from sb3_icopro.common.replay import observations_at, transitions_at
from sb3_icopro.common.segments import SEGMENT_ALIGNMENTS, Segment, SegmentAlignment, cut_segments
from sb3_icopro.labels.types import Correction, Labeler, LabelSink, Query, validate_corrections

SelfCorrectiveAlgorithm = TypeVar("SelfCorrectiveAlgorithm", bound="CorrectiveAlgorithm")

LABELED_BUFFER_ENTRY = "labeled_buffer.npz"

DEFAULT_STEPS_PER_ITERATION = 1000
"""Env steps per iteration when ``steps_per_iteration`` is not given (and the replay buffer holds two of them)."""

ReplacedKeywords = dict[str, tuple[str, str]]

REPLACED_TRAIN_FREQ: ReplacedKeywords = {
    "train_freq": ("trains once per iteration of `steps_per_iteration` env steps", "steps_per_iteration"),
}
"""The SB3 keyword that the iteration schedule replaces in every corrective algorithm: why, and what to set instead."""


def reject_replaced_keywords(algorithm: str, given: dict[str, Any], replaced: ReplacedKeywords = REPLACED_TRAIN_FREQ) -> None:
    """Raise a ValueError naming the first of ``replaced`` that ``given`` sets (not ``None``).

    :param algorithm: the class name, for the message
    :param given: keyword -> value, as passed by the user
    :param replaced: keyword -> (why it is replaced, what to set instead)
    """
    for name, (reason, instead) in replaced.items():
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

    def n_step_samples(self, model: OffPolicyAlgorithm) -> ReplayBufferSamples:
        """The n-step view of the same transitions (the model's replay buffer must be an NStepReplayBuffer)."""
        assert model.replay_buffer is not None
        return transitions_at(model.replay_buffer, self.positions, self.env_indices, model._vec_normalize_env, n_step=True)


class CorrectiveAlgorithm(OffPolicyAlgorithm):
    """Mixin for an SB3 off-policy algorithm that learns from corrective actions (put it first among the bases).

    A subclass calls its SB3 parent's ``__init__`` with ``train_freq=1`` and ``_init_setup_model=False``, then
    :meth:`_init_corrective`; its ``_setup_model`` calls :meth:`_setup_corrective_model`. It implements ``train()``
    (the phases), :meth:`label_fit` and :meth:`log_greedy_actions` (diagnostics), and
    :meth:`actions_differ` (when the labeler's own choice counts as a disagreement).
    """

    replaced_keywords: ClassVar[ReplacedKeywords] = REPLACED_TRAIN_FREQ
    labeled_buffer: LabeledBuffer
    query_selector: QuerySelector

    def _init_corrective(
        self,
        labeler: Labeler | None,
        label_store: LabelSink | None,
        replay_buffer_class: type[ReplayBuffer] | None,
        buffer_size: int,
        steps_per_iteration: int | None,
        segment_length: int,
        segment_alignment: SegmentAlignment,
        queries_per_iteration: int,
        query_selection: QuerySelection,
        max_labels: int | None,
        labeled_buffer_size: int,
        propagation_recent_iterations: int,
        log_diagnostics: bool,
    ) -> None:
        """Set the iteration, query and label parameters (documented by
        :class:`~sb3_icopro.common.corrective_dqn.CorrectiveDQN`, which takes the same ones)."""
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

    def _setup_corrective_model(self, sb3_setup: Callable[[], None]) -> None:
        """Check the parameters, choose the replay buffer, set the iteration length, run ``sb3_setup`` (the SB3
        set-up that builds the networks and the buffer), then make the labeled buffer and the recorder."""
        self._check_hyperparameters()
        self.query_selector = make_selector(self.query_selection)
        self._choose_replay_buffer()
        self.train_freq = TrainFreq(self.steps_per_iteration // self.n_envs, TrainFrequencyUnit.STEP)  # type: ignore[assignment]
        with warnings.catch_warnings():
            # SB3 warns that a buffer it did not choose gets no n_steps: _choose_replay_buffer has given it them.
            warnings.filterwarnings("ignore", message=r"`n_steps=\d+` is ignored because a custom `replay_buffer_class`")
            sb3_setup()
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

    def newest_observations(self) -> th.Tensor | dict[str, th.Tensor]:
        """The newest iteration's observations of every env, normalised as the networks see them, as one batch."""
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
        return obs_tensor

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
        validate_corrections(queries, corrections, action_space=self.action_space)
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
            return select_segments(
                self.query_selector,
                self,  # type: ignore[arg-type]
                segments,
                min(self.queries_per_iteration, len(segments)),
            )
        finally:
            self.policy.set_training_mode(True)

    def stored_actions(self, positions: np.ndarray, env_index: int) -> np.ndarray:
        """The agent's actions at ``positions`` of env ``env_index``, as a labeler sees them: ``(T,)`` integers
        for a Discrete space (overridden for Box spaces, whose buffer holds scaled actions)."""
        assert self.replay_buffer is not None
        return self.replay_buffer.actions[positions, env_index, 0].astype(np.int64)

    def make_queries(self, segments: Sequence[tuple[int, Segment]]) -> list[Query]:
        """Build the queries for (segment index, segment) pairs from the replay buffer and the recorder.

        Their observations are those the replay buffer stores: before a ``VecNormalize``'s normalisation (what a
        labeler and a person understand), which the network gets when the labels are sampled.
        """
        assert self.replay_buffer is not None
        buffer = self.replay_buffer
        action_names = display_action_names(self.env) if self.env is not None else None
        n_actions = int(self.action_space.n) if isinstance(self.action_space, spaces.Discrete) else None
        queries = []
        for segment_index, segment in segments:
            positions, env_index = segment.positions, segment.env_index
            queries.append(
                Query(
                    observations=self._raw_observations(positions, env_index),
                    actions=self.stored_actions(positions, env_index),
                    rewards=buffer.rewards[positions, env_index].copy(),
                    infos=self._recorder.infos(positions, env_index),
                    iteration=self.iteration,
                    segment_index=segment_index,
                    buffer_positions=positions.copy(),
                    env_index=env_index,
                    frames=self._recorder.frames(positions, env_index),
                    action_names=action_names,
                    n_actions=n_actions,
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
        dtype = self.labeled_buffer.actions.dtype  # type: ignore[attr-defined]
        batches = []
        for query, correction in zip(queries, corrections, strict=True):
            if correction.skipped:
                continue
            if correction.all_good:
                steps = np.arange(len(query))
                label_actions = query.actions.copy()
            else:
                steps = np.array(sorted(correction.actions), dtype=np.int64)
                label_actions = np.array([correction.actions[int(step)] for step in steps], dtype=dtype)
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

    def propagation_minibatches(self) -> Iterator[PropagationBatch]:
        """The propagation phase's minibatches over the recent transitions, read from the replay buffer one by one."""
        assert self.replay_buffer is not None
        positions, env_indices = self._recent_transitions()
        for batch in self._propagation_batches():
            batch = batch[np.argsort(env_indices[batch], kind="stable")]
            batch_positions, batch_envs = positions[batch], env_indices[batch]
            samples = transitions_at(self.replay_buffer, batch_positions, batch_envs, self._vec_normalize_env)
            yield PropagationBatch(samples, batch_positions, batch_envs)

    def record_means(self, logs: dict[str, list[float]]) -> None:
        """Record each loss's mean over the phase under ``train/`` (and ``train/n_updates``)."""
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for name, values in logs.items():
            self.logger.record(f"train/{name}", float(np.mean(values)))

    # -------------------------------------------------------------------------------------------------- learning
    def learn(
        self: SelfCorrectiveAlgorithm,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfCorrectiveAlgorithm:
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
        cls: type[SelfCorrectiveAlgorithm],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfCorrectiveAlgorithm:
        """Load a model saved by :meth:`save`, labels included. Pass ``labeler=...`` to keep querying."""
        reject_replaced_keywords(cls.__name__, kwargs, cls.replaced_keywords)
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
