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
    segment_cut="whole",  # whole 10-step segments only, as when the tests and fixtures built on it were written
    queries_per_iteration=4,
    propagation_recent_iterations=5,
    n_steps=3,
    batch_size=32,
    buffer_size=2000,
    finetune_max_epochs=50,
    learning_starts=0,
)


# Iterations of 60 steps over a 300-transition buffer: for tests that run a few iterations on image envs or subprocesses.
TINY_ICOPRO = dict(
    steps_per_iteration=60,
    segment_length=10,
    segment_cut="whole",  # as SMALL_ICOPRO
    queries_per_iteration=2,
    propagation_recent_iterations=2,
    n_steps=3,
    batch_size=16,
    buffer_size=300,
    labeled_buffer_size=200,
)


def first_state_correction(action: int = 0) -> Any:
    """A labeler answer that corrects step 0 of every segment to ``action``."""
    return lambda query: Correction({0: action})


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


class FrameEnv(gym.Env):
    """Images from its own seeded RNG, in episodes of scripted lengths that end by termination or truncation.

    :param frame_shape: the shape of one uint8 frame
    :param episodes: (length, truncated) of each episode in turn, cycled
    :param zero_frames: probability that a frame is all zeros (as VecFrameStack's padding looks)
    :param n_actions: actions; the reward is 1 for action 0, else 0
    """

    def __init__(
        self,
        frame_shape: tuple[int, ...] = (36, 36, 1),
        episodes: Sequence[tuple[int, bool]] = ((30, False), (20, True)),
        zero_frames: float = 0.0,
        n_actions: int = 3,
    ) -> None:
        self.observation_space = gym.spaces.Box(0, 255, frame_shape, np.uint8)
        self.action_space = gym.spaces.Discrete(n_actions)
        self.episodes = list(episodes)
        self.zero_frames = zero_frames
        self.n_episodes = -1
        self.t = 0

    def _frame(self) -> np.ndarray:
        if self.zero_frames > 0 and self.np_random.random() < self.zero_frames:
            return np.zeros(self.observation_space.shape, np.uint8)
        return self.np_random.integers(0, 256, self.observation_space.shape, dtype=np.uint8)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.n_episodes += 1
        self.t = 0
        return self._frame(), {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.t += 1
        length, truncated = self.episodes[self.n_episodes % len(self.episodes)]
        end = self.t >= length
        return self._frame(), float(action == 0), end and not truncated, end and truncated, {}
