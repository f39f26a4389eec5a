"""Scripted experts: hand-written policies that need no training, usable as policies and as labelers."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np


class ScriptedExpert(ABC):
    """A policy written by hand that acts from one observation and, when it needs them, the step's info dict.

    It offers SB3's ``predict`` so it can stand wherever a model does (evaluation, :class:`OracleLabeler`).
    """

    @abstractmethod
    def act(self, observation: np.ndarray, info: Mapping[str, Any]) -> int:
        """The expert's action in one state."""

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
        actions = np.array([self.act(row, info) for row, info in zip(rows, infos, strict=True)], dtype=np.int64)
        return (actions[0] if single else actions), None

    def split_rows(self, observation: np.ndarray) -> tuple[np.ndarray, bool]:
        """The observation as a batch of rows, and whether it was a single observation (then one action is returned)."""
        return (observation, False) if observation.ndim > 1 else (observation[None], True)
