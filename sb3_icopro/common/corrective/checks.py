"""The argument checks of every corrective algorithm: replaced SB3 keywords, the iteration schedule, queries, buffers."""

from __future__ import annotations

from typing import Any, Protocol

from gymnasium import spaces
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

from sb3_icopro.common.query_selection import QuerySelection, QuerySelector
from sb3_icopro.common.segments import SEGMENT_ALIGNMENTS, SEGMENT_CUTS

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


class CorrectiveParameters(Protocol):
    """The parameters of a corrective algorithm that :func:`check_corrective_parameters` reads."""

    @property
    def n_envs(self) -> int: ...
    @property
    def steps_per_iteration(self) -> int: ...
    @property
    def segment_length(self) -> int: ...
    @property
    def segment_alignment(self) -> str: ...
    @property
    def segment_cut(self) -> str: ...
    @property
    def queries_per_iteration(self) -> int: ...
    @property
    def query_selection(self) -> QuerySelection: ...
    @property
    def gradient_steps(self) -> int: ...
    @property
    def buffer_size(self) -> int: ...
    @property
    def n_steps(self) -> int: ...
    @property
    def observation_space(self) -> spaces.Space: ...
    @property
    def propagation_recent_iterations(self) -> int: ...
    @property
    def max_labels(self) -> int | None: ...
    @property
    def replay_buffer_class(self) -> type[ReplayBuffer] | None: ...


def check_corrective_parameters(model: CorrectiveParameters, algorithm: str) -> None:
    """Raise a ValueError, saying what to change, for the first parameter of ``model`` that the loop cannot run with.

    :param model: the algorithm, once its number of envs is known
    :param algorithm: the class name, for the messages
    """
    n_envs = model.n_envs
    steps = model.steps_per_iteration
    checks = [
        (steps >= 1, f"steps_per_iteration must be >= 1, got {steps}"),
        (steps % n_envs == 0, f"steps_per_iteration ({steps}) must be a multiple of the number of envs ({n_envs})"),
        (model.segment_length >= 1, f"segment_length must be >= 1, got {model.segment_length}"),
        (
            model.segment_length <= steps // n_envs,
            f"segment_length ({model.segment_length}) is longer than an iteration's steps per env "
            f"({steps // n_envs}): lower segment_length or raise steps_per_iteration",
        ),
        (
            model.segment_alignment in SEGMENT_ALIGNMENTS,
            f"segment_alignment must be one of {SEGMENT_ALIGNMENTS}, got {model.segment_alignment!r}",
        ),
        (
            model.segment_cut in SEGMENT_CUTS,
            f"segment_cut must be one of {SEGMENT_CUTS}, got {model.segment_cut!r}",
        ),
        (model.queries_per_iteration >= 0, f"queries_per_iteration must be >= 0, got {model.queries_per_iteration}"),
        (
            isinstance(model.query_selection, str | QuerySelector),
            f"query_selection must be a selector's name or a QuerySelector, got {model.query_selection!r}",
        ),
        (
            model.gradient_steps == -1 or model.gradient_steps >= 1,
            f"gradient_steps must be -1 (one pass over recent transitions) or >= 1, got {model.gradient_steps}",
        ),
        (
            model.buffer_size // n_envs > steps // n_envs,
            f"buffer_size ({model.buffer_size}) must exceed steps_per_iteration ({steps}): "
            f"raise buffer_size, or lower steps_per_iteration (e.g. to "
            f"{default_steps_per_iteration(model.buffer_size, n_envs)}, its default for this buffer)",
        ),
        (model.n_steps >= 1, f"n_steps must be >= 1, got {model.n_steps}"),
        (
            not (isinstance(model.observation_space, spaces.Dict) and model.n_steps > 1),
            "SB3 has no n-step replay buffer for Dict observations: use n_steps=1 with MultiInputPolicy",
        ),
        (model.propagation_recent_iterations >= 1, "propagation_recent_iterations must be >= 1"),
        (model.max_labels is None or model.max_labels >= 0, "max_labels must be None or >= 0"),
        (
            model.replay_buffer_class is None or not issubclass(model.replay_buffer_class, HerReplayBuffer),
            f"{algorithm} does not support HerReplayBuffer",
        ),
        (
            model.n_steps == 1
            or model.replay_buffer_class is None
            or issubclass(model.replay_buffer_class, NStepReplayBuffer),
            f"n_steps={model.n_steps} needs an NStepReplayBuffer, got {getattr(model.replay_buffer_class, '__name__', '')}",
        ),
    ]
    for ok, message in checks:
        if not ok:
            raise ValueError(message)


__all__ = [
    "DEFAULT_STEPS_PER_ITERATION",
    "REPLACED_TRAIN_FREQ",
    "CorrectiveParameters",
    "ReplacedKeywords",
    "check_corrective_parameters",
    "default_steps_per_iteration",
    "reject_replaced_keywords",
]
