"""Scripted experts: hand-written policies that need no training, usable as policies and as labelers."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np


class ScriptedExpert(ABC):
    """A policy written by hand that acts from one observation and, when it needs them, the step's info dict.

    It offers SB3's ``predict`` so it can stand wherever a model does (evaluation, :class:`OracleLabeler`). An
    expert that scores every action (as a planner does) may also implement :meth:`action_values`, which lets
    :class:`OracleLabeler` correct the states where the agent's action costs the most, as it does with a DQN's
    Q-values.

    For a ``Box`` action space, :meth:`act` returns an action vector, ``action_dtype`` is a float type, and the
    expert has an ``action_tolerance``: per action dimension, the difference under which an agent's action counts
    as the expert's own (what :class:`OracleLabeler` leaves uncorrected).
    """

    action_dtype: ClassVar[type[np.generic]] = np.int64
    """The dtype of :meth:`predict`'s actions: ``np.int64`` for a discrete action space."""

    @abstractmethod
    def act(self, observation: np.ndarray, info: Mapping[str, Any]) -> int | np.ndarray:
        """The expert's action in one state: an action index, or an action vector for a Box action space."""

    def action_values(self, observation: np.ndarray, info: Mapping[str, Any]) -> np.ndarray | None:
        """The expert's value of each action in one state, or ``None`` when it has none (the default).

        :param observation: one observation
        :param info: the step's info dict
        :return: (n_actions,) values, larger is better, on the scale of the expert's own estimate of the return
            (differences between actions are what :class:`OracleLabeler` compares); ``None`` without values
        """
        return None

    def act_with_values(self, observation: np.ndarray, info: Mapping[str, Any]) -> tuple[int | np.ndarray, np.ndarray | None]:
        """:meth:`act` and :meth:`action_values` of one state; experts that compute both at once override it."""
        return self.act(observation, info), self.action_values(observation, info)

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
        infos: Sequence[Mapping[str, Any]] | None = None,
    ) -> tuple[np.ndarray, None]:
        """Batched :meth:`act`, with SB3's ``predict`` signature (``infos``, when given, one per row)."""
        rows, single = self.split_rows(np.asarray(observation))
        infos = infos if infos is not None else [{}] * len(rows)
        actions = np.array([self.act(row, info) for row, info in zip(rows, infos, strict=True)], dtype=self.action_dtype)
        return (actions[0] if single else actions), None

    def predict_values(self, observations: np.ndarray, infos: Sequence[Mapping[str, Any]] | None = None) -> np.ndarray | None:
        """Batched :meth:`action_values`.

        :param observations: a batch of observations (a single one counts as a batch of one)
        :param infos: one info dict per row; empty dicts when ``None``
        :return: (N, n_actions) values, one row per observation, or ``None`` when the expert has no values
        """
        rows, _ = self.split_rows(np.asarray(observations))
        infos = infos if infos is not None else [{}] * len(rows)
        values = []
        for row, info in zip(rows, infos, strict=True):
            row_values = self.action_values(row, info)
            if row_values is None:
                return None
            values.append(np.asarray(row_values, dtype=np.float64))
        return np.stack(values)

    def predict_with_values(
        self, observations: np.ndarray, infos: Sequence[Mapping[str, Any]] | None = None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Batched :meth:`act_with_values`: the actions and the values of a batch, each state evaluated once.

        :param observations: a batch of observations (a single one counts as a batch of one)
        :param infos: one info dict per row; empty dicts when ``None``
        :return: (N,) actions and (N, n_actions) values (``None`` when the expert has none)
        """
        rows, _ = self.split_rows(np.asarray(observations))
        infos = infos if infos is not None else [{}] * len(rows)
        decisions = [self.act_with_values(row, info) for row, info in zip(rows, infos, strict=True)]
        actions = np.array([action for action, _ in decisions], dtype=self.action_dtype)
        values = [row_values for _, row_values in decisions]
        if not values or any(row_values is None for row_values in values):
            return actions, None
        return actions, np.stack([np.asarray(row_values, dtype=np.float64) for row_values in values])

    def split_rows(self, observation: np.ndarray) -> tuple[np.ndarray, bool]:
        """The observation as a batch of rows, and whether it was a single observation (then one action is returned)."""
        return (observation, False) if observation.ndim > 1 else (observation[None], True)
