"""Shared test helpers: small envs, a recording logger, scripted labelers."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.logger import KVWriter, Logger

from sb3_icopro.envs import ProxyRewardWrapper, zero_reward
from sb3_icopro.labelers import Correction, Labeler, Query


class RecordingWriter(KVWriter):
    """Keeps every key/value the logger dumps."""

    def __init__(self) -> None:
        self.records: list[dict[str, Any]] = []

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, Any], step: int = 0) -> None:
        self.records.append(dict(key_values))

    @property
    def keys(self) -> set[str]:
        return {key for record in self.records for key in record}

    def values(self, key: str) -> list[Any]:
        return [record[key] for record in self.records if key in record]


@pytest.fixture
def recording_logger() -> tuple[Logger, RecordingWriter]:
    writer = RecordingWriter()
    return Logger(folder=None, output_formats=[writer]), writer


class ScriptedLabeler(Labeler):
    """Answers with a fixed function of the query; remembers every query it saw."""

    def __init__(self, answer: Any) -> None:
        self.answer = answer
        self.seen: list[Query] = []

    def label(self, queries: Sequence[Query]) -> list[Correction]:
        self.seen.extend(queries)
        return [self.answer(query) for query in queries]


def cartpole_zero_proxy() -> gym.Env:
    return ProxyRewardWrapper(gym.make("CartPole-v1"), zero_reward)


SMALL_ICOPRO = dict(
    steps_per_iteration=200,
    segment_length=10,
    queries_per_iteration=4,
    propagation_recent_iterations=5,
    n_steps=3,
    batch_size=32,
    buffer_size=2000,
    finetune_max_epochs=50,
    learning_starts=0,
)


def first_state_correction(action: int = 0) -> Any:
    """A labeler answer that corrects step 0 of every segment to ``action``."""
    return lambda query: Correction({0: action})


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)
