"""Every key the package logs is in docs/icopro.md's "Logged values" tables, with what it means.

Two views of "every key": the literal keys (and f-string families) of each ``logger.record`` call in the source, and
the keys each algorithm of the package actually records in a short run (loss terms and query scores are named at
run time). SB3's ``time/`` keys are SB3's own and left out.
"""

from __future__ import annotations

import ast
import pathlib
import re
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from conftest import ScriptedLabeler
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import KVWriter, Logger

import sb3_icopro
from sb3_icopro import PVP, PVPTD3, RLIF, DQfD, ICoPro, ICoProSAC
from sb3_icopro.labelers import Correction

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGE = pathlib.Path(sb3_icopro.__file__).parent
DOCS = ROOT / "docs" / "icopro.md"
# Families whose names come from a dict at run time (the loss terms of each algorithm's propagation phase, the fit
# of the labels after each phase): the short runs below check each of their keys.
RUN_TIME_FAMILIES = {"train/<name>", "diagnostics/<key>"}


def documented_patterns() -> list[re.Pattern[str]]:
    """The keys in the first column of the tables under "## Logged values": ``{a,b}`` is either, ``<...>`` any name."""
    section = DOCS.read_text().split("## Logged values", 1)[1].split("\n## ", 1)[0]
    patterns = []
    for line in section.splitlines():
        if not line.startswith("| `"):
            continue
        for key in re.findall(r"`([^`]+)`", line.split("|")[1]):
            regex = re.escape(key)
            regex = re.sub(r"\\\{([^}]+)\\\}", lambda match: "(" + match.group(1).replace(",", "|") + ")", regex)
            patterns.append(re.compile(re.sub(r"<[^>]+>", "[^/]+", regex.replace("\\<", "<").replace("\\>", ">"))))
    assert patterns, f"no table of logged keys under '## Logged values' in {DOCS}"
    return patterns


def undocumented(keys: set[str]) -> list[str]:
    patterns = documented_patterns()
    return sorted(key for key in keys if not any(pattern.fullmatch(key) for pattern in patterns))


def family_part(part: ast.expr) -> str:
    """A piece of an f-string key: its text, or ``<name>`` for a placeholder ``{name}``."""
    if isinstance(part, ast.FormattedValue):
        return f"<{ast.unparse(part.value)}>"
    assert isinstance(part, ast.Constant) and isinstance(part.value, str)
    return part.value


def recorded_in_source() -> set[str]:
    """The first argument of every ``logger.record(...)`` in the package: a literal key, or an f-string family with
    ``<name>`` for each placeholder."""
    keys = set()
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "record"):
                continue
            owner = node.func.value
            if not (isinstance(owner, ast.Attribute) and owner.attr == "logger") or not node.args:
                continue
            key = node.args[0]
            if isinstance(key, ast.Constant) and isinstance(key.value, str):
                keys.add(key.value)
            elif isinstance(key, ast.JoinedStr):
                keys.add("".join(family_part(part) for part in key.values))
    return keys


def test_every_key_recorded_in_the_source_is_documented():
    keys = recorded_in_source()
    assert {"train/finetune_n_updates", "rollout/ep_true_rew_mean", "diagnostics/greedy_<name>"} <= keys
    assert not undocumented(keys - RUN_TIME_FAMILIES), f"add these to the tables under 'Logged values' in {DOCS}"


class KeyCollector(KVWriter):
    """An SB3 logger output that keeps the name of every key written."""

    def __init__(self) -> None:
        self.keys: set[str] = set()

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, tuple[str, ...]], step: int = 0) -> None:
        self.keys.update(key_values)


class ShortEpisodes(gym.Env):
    """Random Box observations, episodes of 9 steps, reward 0: enough for a few tiny iterations of any algorithm."""

    def __init__(self, action_space: gym.spaces.Space) -> None:
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.action_space = action_space
        self.steps = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.steps = 0
        return self.observation_space.sample(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.steps += 1
        return self.observation_space.sample(), 0.0, False, self.steps >= 9, {}


@pytest.mark.parametrize("algorithm", [ICoPro, PVP, RLIF, DQfD, ICoProSAC, PVPTD3], ids=lambda cls: cls.__name__)
def test_every_key_an_algorithm_records_is_documented(algorithm):
    box = algorithm in (ICoProSAC, PVPTD3)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32) if box else gym.spaces.Discrete(2)
    env = make_vec_env(lambda: ShortEpisodes(action_space), n_envs=1, seed=0)
    correction = np.ones(1, np.float32) if box else 1
    kwargs: dict[str, Any] = dict(steps_per_iteration=30, segment_length=5, queries_per_iteration=2, batch_size=8)
    if algorithm in (ICoPro, ICoProSAC):
        kwargs.update(finetune_max_epochs=2, query_selection="uncertainty")  # scored queries: queries/score_...
    model = algorithm(
        "MlpPolicy",
        env,
        labeler=ScriptedLabeler(lambda query: Correction({0: correction})),
        buffer_size=200,
        learning_starts=0,
        policy_kwargs={"net_arch": [8]},
        seed=0,
        **kwargs,
    )
    collector = KeyCollector()
    model.set_logger(Logger(folder=None, output_formats=[collector]))
    model.learn(90)
    keys = {key for key in collector.keys if not key.startswith("time/")}
    assert {"train/iteration", "labels/total", "diagnostics/propagation_agreement"} <= keys
    if algorithm in (ICoPro, ICoProSAC):
        assert {"train/finetune_n_updates", "queries/score_chosen_mean"} <= keys
    assert not undocumented(keys), f"add these to the tables under 'Logged values' in {DOCS}"
