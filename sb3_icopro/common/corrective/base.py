"""The algorithm base every corrective algorithm shares, whatever its action space: the iteration schedule, the
collection hooks, the query round, the propagation minibatches, saving and loading.

:class:`CorrectiveAlgorithm` is a mixin for an SB3 off-policy algorithm (``class X(CorrectiveAlgorithm, DQN)``,
``class Y(CorrectiveAlgorithm, SAC)``). Each iteration collects ``steps_per_iteration`` env steps; then the
subclass's ``train()`` queries the labeler on segments of the newest steps (:meth:`CorrectiveAlgorithm.query_labels`)
and learns from the labels over the recent transitions (:meth:`CorrectiveAlgorithm.propagation_minibatches`).
The DQN family is :class:`~sb3_icopro.common.corrective.dqn.CorrectiveDQN`, the continuous-action family
:class:`~sb3_icopro.common.corrective.actor_critic.CorrectiveActorCritic`.
"""

from __future__ import annotations

import io
import pathlib
import warnings
from collections.abc import Callable, Iterator, Sequence
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.type_aliases import (
    GymEnv,
    MaybeCallback,
    ReplayBufferSamples,
    RolloutReturn,
    TrainFreq,
    TrainFrequencyUnit,
)
from stable_baselines3.common.vec_env import VecEnv

from sb3_icopro.common.batching import TensorObservations, replay_observations
from sb3_icopro.common.corrective.buffers import choose_replay_buffer
from sb3_icopro.common.corrective.checks import (
    REPLACED_TRAIN_FREQ,
    ReplacedKeywords,
    check_corrective_parameters,
    default_steps_per_iteration,
    reject_replaced_keywords,
)
from sb3_icopro.common.corrective.propagation import PropagationBatch, propagation_minibatches
from sb3_icopro.common.corrective.reporting import DiagnosticsLogging
from sb3_icopro.common.corrective.round import QueryRound, discrete_actions
from sb3_icopro.common.corrective.saving import append_labels, read_labels
from sb3_icopro.common.labeled_buffer import LabeledBuffer
from sb3_icopro.common.query_selection import QuerySelection, QuerySelector, SegmentSelection, make_selector, select_segments
from sb3_icopro.common.recorder import IterationRecorder
from sb3_icopro.common.replay import transitions_at
from sb3_icopro.common.segments import Segment, SegmentAlignment, SegmentCut
from sb3_icopro.labels.types import Correction, Labeler, LabelSink, Query, validate_corrections

SelfCorrectiveAlgorithm = TypeVar("SelfCorrectiveAlgorithm", bound="CorrectiveAlgorithm")


class CorrectiveAlgorithm(DiagnosticsLogging):
    """Mixin for an SB3 off-policy algorithm that learns from corrective actions (put it first among the bases).

    A subclass calls its SB3 parent's ``__init__`` with ``train_freq=1`` and ``_init_setup_model=False``, then
    :meth:`_init_corrective` (keyword arguments only); its ``_setup_model`` calls :meth:`_setup_corrective_model`.
    It implements ``train()`` (the phases), ``label_fit`` and ``log_greedy_actions`` (diagnostics, see
    :class:`~sb3_icopro.common.corrective.reporting.DiagnosticsLogging`),
    ``actions_differ`` (when the labeler's own choice counts as a disagreement), and what the query selectors
    read of it (:class:`~sb3_icopro.common.query_selection.SelectionModel`: the per-state quantities of its family).
    """

    replaced_keywords: ClassVar[ReplacedKeywords] = REPLACED_TRAIN_FREQ
    labeled_buffer: LabeledBuffer
    query_selector: QuerySelector

    def _init_corrective(
        self,
        *,
        labeler: Labeler | None,
        label_store: LabelSink | None,
        replay_buffer_class: type[ReplayBuffer] | None,
        buffer_size: int,
        steps_per_iteration: int | None,
        segment_length: int,
        segment_alignment: SegmentAlignment,
        segment_cut: SegmentCut,
        queries_per_iteration: int,
        query_selection: QuerySelection,
        max_labels: int | None,
        labeled_buffer_size: int,
        propagation_recent_iterations: int,
        log_diagnostics: bool,
    ) -> None:
        """Set the iteration, query and label parameters (documented by
        :class:`~sb3_icopro.common.corrective.dqn.CorrectiveDQN`, which takes the same ones)."""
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
        self.segment_cut = segment_cut
        self.queries_per_iteration = queries_per_iteration
        self.query_selection = query_selection
        self.max_labels = max_labels
        self.labeled_buffer_size = labeled_buffer_size
        self.propagation_recent_iterations = propagation_recent_iterations
        self.log_diagnostics = log_diagnostics
        # Iterations whose train() has run, and labels obtained from queries (not those given up front).
        self.iteration = 0
        self.n_queried_labels = 0
        self.labeler_names: list[str] = []
        """The :attr:`~sb3_icopro.labels.types.Labeler.name` (wrappers and their parameters) of every labeler that has
        answered queries, in the order each was first asked; saved with the model, where the labeler is not."""

    # -------------------------------------------------------------------------------------------------- set-up
    def _check_hyperparameters(self) -> None:
        """Raise a ValueError for a parameter the loop cannot run with (subclasses add their own checks)."""
        check_corrective_parameters(self, type(self).__name__)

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
        """Set ``replay_buffer_class`` and complete ``replay_buffer_kwargs`` (see
        :func:`~sb3_icopro.common.corrective.buffers.choose_replay_buffer`)."""
        self.replay_buffer_class = choose_replay_buffer(
            chosen_by_user=not self._auto_replay_buffer,
            buffer_class=self.replay_buffer_class,
            buffer_kwargs=self.replay_buffer_kwargs,
            env=self.env,
            observation_space=self.observation_space,
            n_steps=self.n_steps,
            gamma=self.gamma,
            algorithm=type(self).__name__,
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
        self.record_labeler_name(self.labeler.name)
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

    def record_labeler_name(self, name: str) -> None:
        """Add ``name`` to :attr:`labeler_names` unless it is there: a run whose labeler changed keeps each."""
        if name not in self.labeler_names:
            self.labeler_names.append(name)

    @property
    def label_budget_spent(self) -> bool:
        return self.max_labels is not None and self.n_queried_labels >= self.max_labels

    def query_round(self) -> QueryRound:
        """The newest iteration's :class:`~sb3_icopro.common.corrective.round.QueryRound`."""
        assert self.replay_buffer is not None and isinstance(self.train_freq, TrainFreq)
        return QueryRound(
            replay_buffer=self.replay_buffer,
            labeled_buffer=self.labeled_buffer,
            recorder=self._recorder,
            iteration=self.iteration,
            steps_per_env=self.train_freq.frequency,
            segment_length=self.segment_length,
            segment_alignment=self.segment_alignment,
            segment_cut=self.segment_cut,
            stored_actions=self.stored_actions,
            env=self.env,
            action_space=self.action_space,
        )

    def _newest_positions(self) -> np.ndarray:
        """Replay-buffer positions of the newest iteration, in time order."""
        return self.query_round().newest_positions()

    def candidate_segments(self) -> list[Segment]:
        """The newest iteration's segments that could be queried, env by env, in time order."""
        return self.query_round().candidate_segments()

    def select_segments(self) -> SegmentSelection:
        """Choose ``queries_per_iteration`` of the candidate segments with the ``query_selection`` selector."""
        segments = self.candidate_segments()
        self.policy.set_training_mode(False)
        try:
            return select_segments(self.query_selector, self, segments, min(self.queries_per_iteration, len(segments)))
        finally:
            self.policy.set_training_mode(True)

    def stored_actions(self, positions: np.ndarray, env_index: int) -> np.ndarray:
        """The agent's actions at ``positions`` of env ``env_index``, as a labeler sees them: ``(T,)`` integers
        for a Discrete space (overridden for Box spaces, whose buffer holds scaled actions)."""
        assert self.replay_buffer is not None
        return discrete_actions(self.replay_buffer)(positions, env_index)

    def make_queries(self, segments: Sequence[tuple[int, Segment]]) -> list[Query]:
        """Build the queries for (segment index, segment) pairs (see
        :meth:`~sb3_icopro.common.corrective.round.QueryRound.make_queries`)."""
        return self.query_round().make_queries(segments)

    def store_corrections(self, queries: Sequence[Query], corrections: Sequence[Correction]) -> int:
        """Put validated answers into the labeled buffer, all or nothing, and count them against ``max_labels``
        (see :meth:`~sb3_icopro.common.corrective.round.QueryRound.store_corrections`).

        :return: the number of labels added
        """
        n_new = self.query_round().store_corrections(queries, corrections)
        self.n_queried_labels += n_new
        return n_new

    # what the query selectors read (SelectionModel); the per-state quantities are the family's -----------------
    def replay_observations(self, positions: np.ndarray, env_indices: np.ndarray) -> TensorObservations:
        """The stored observations at (``positions``, ``env_indices``), normalised as in training, on the device."""
        assert self.replay_buffer is not None
        return replay_observations(self.replay_buffer, positions, env_indices, self._vec_normalize_env, self.device)

    def replay_transitions(self, positions: np.ndarray, env_indices: np.ndarray) -> ReplayBufferSamples:
        """The 1-step transitions at (``positions``, ``env_indices``), normalised as in training."""
        assert self.replay_buffer is not None
        return transitions_at(self.replay_buffer, positions, env_indices, self._vec_normalize_env)

    def labeled_observations(self, indices: np.ndarray) -> TensorObservations:
        """The labeled buffer's observations at ``indices``, normalised as in training."""
        return self.labeled_buffer.get(indices, self._vec_normalize_env)[0]

    def value_spread(self, observations: TensorObservations) -> np.ndarray:
        """(N,) how unsure the model is of its action in each state (the ``"uncertainty"`` selector's score)."""
        raise NotImplementedError

    def reference_disagreement(self, observations: TensorObservations) -> np.ndarray:
        """(N,) how far the model's action is from its reference network's (the ``"disagreement"`` score)."""
        raise NotImplementedError

    def td_errors(self, samples: ReplayBufferSamples) -> th.Tensor:
        """(N,) the absolute 1-step TD error of each transition on its proxy reward (the ``"td_error"`` score)."""
        raise NotImplementedError

    def state_features(self, observations: TensorObservations) -> th.Tensor:
        """(N, features) what the model's last layer reads (the ``"novelty"`` selector's feature space)."""
        raise NotImplementedError

    # propagation phase ---------------------------------------------------------------------------------------
    def propagation_minibatches(self) -> Iterator[PropagationBatch]:
        """The propagation phase's minibatches over the transitions of the last ``propagation_recent_iterations``
        iterations: one shuffled pass, or ``gradient_steps`` batches (see
        :func:`~sb3_icopro.common.corrective.propagation.propagation_minibatches`)."""
        assert self.replay_buffer is not None and isinstance(self.train_freq, TrainFreq)
        steps_per_env = self.propagation_recent_iterations * self.train_freq.frequency
        return propagation_minibatches(
            self.replay_buffer, steps_per_env, self.batch_size, self.gradient_steps, self._vec_normalize_env
        )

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
        append_labels(path, self.labeled_buffer.to_bytes())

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
        data, source = read_labels(path)
        if data is not None:
            model.labeled_buffer.load_bytes(data, source=source)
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
