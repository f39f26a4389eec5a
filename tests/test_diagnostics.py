"""Diagnostics of whether the labels stick: computed by hand on tiny cases, and logged once per iteration."""

import io

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import SMALL_ICOPRO, ScriptedLabeler, cartpole_zero_proxy
from gymnasium import spaces
from stable_baselines3.common.logger import HumanOutputFormat, Logger

from sb3_icopro import DQfD, ICoPro
from sb3_icopro.common.diagnostics import action_log_names, action_shares, disagreement_share, label_fit
from sb3_icopro.common.labeled_buffer import LabeledBuffer
from sb3_icopro.envs import ProxyRewardWrapper, zero_reward
from sb3_icopro.labelers import Correction, Labeler, Query

# Q-values of four one-dimensional states 0..3, three actions.
Q_TABLE = th.tensor(
    [
        [1.0, 0.0, 0.0],  # greedy 0, wins by 1.0
        [0.0, 2.0, 1.5],  # greedy 1, wins by 0.5
        [0.0, 0.0, 3.0],  # greedy 2
        [0.2, 0.1, 0.0],  # greedy 0, wins by 0.1
    ]
)


def table_q(observations: th.Tensor) -> th.Tensor:
    return Q_TABLE[observations.reshape(-1).long()]


def small_buffer() -> LabeledBuffer:
    labels = LabeledBuffer(10, spaces.Box(0, 3, (1,), dtype=np.float32), spaces.Discrete(3), device="cpu")
    # Two corrections: state 0 -> 0 (agrees, margin 1.0), state 1 -> 2 (disagrees, margin 1.5 - 2.0 = -0.5).
    labels.add(np.array([[0.0], [1.0]]), np.array([0, 2]), is_correction=np.array([True, True]))
    # Three "all good": state 2 -> 2 (margin 3), state 3 -> 0 (margin 0.1), state 3 -> 1 (margin -0.1).
    labels.add(np.array([[2.0], [3.0], [3.0]]), np.array([2, 0, 1]), is_correction=np.array([False, False, False]))
    return labels


def test_label_fit_by_hand():
    fit = label_fit(table_q, small_buffer())
    assert fit is not None
    assert fit.agreement == pytest.approx(3 / 5)
    assert fit.agreement_corrections == pytest.approx(1 / 2)
    assert fit.agreement_all_good == pytest.approx(2 / 3)
    assert fit.margin == pytest.approx((1.0 - 0.5 + 3.0 + 0.1 - 0.1) / 5)
    assert fit.margin_corrections == pytest.approx((1.0 - 0.5) / 2)
    logged = fit.as_dict("x")
    assert logged["x_agreement_corrections"] == pytest.approx(0.5)


def test_label_fit_leaves_out_kinds_that_are_absent():
    labels = LabeledBuffer(4, spaces.Box(0, 3, (1,), dtype=np.float32), spaces.Discrete(3), device="cpu")
    assert label_fit(table_q, labels) is None
    labels.add(np.array([[2.0]]), np.array([2]), is_correction=np.array([False]))
    logged = label_fit(table_q, labels).as_dict()  # type: ignore[union-attr]
    assert "label_agreement_corrections" not in logged and "label_margin_corrections" not in logged
    assert logged["label_agreement_all_good"] == 1.0


def test_action_shares_names_and_disagreement():
    assert action_shares(np.array([0, 2, 2, 2]), 4).tolist() == [0.25, 0.0, 0.75, 0.0]
    assert action_log_names(2, ["LANE LEFT", "IDLE"]) == ["lane_left", "idle"]
    assert action_log_names(2, None) == ["action_0", "action_1"]
    assert action_log_names(2, ["only one"]) == ["action_0", "action_1"]
    assert disagreement_share([np.array([0, 1]), np.array([1, 1])], [np.array([0, 0]), None]) == 0.5
    assert disagreement_share([np.array([0, 1])], [None]) is None


class PreferringLabeler(Labeler):
    """Always prefers action 0; corrects the first state of a segment where the agent did otherwise."""

    def label(self, queries):
        answers = []
        for query in queries:
            wrong = np.flatnonzero(query.actions != 0)
            answers.append(Correction({int(wrong[0]): 0}) if len(wrong) else Correction({}))
        return answers

    def preferred_actions(self, query: Query) -> np.ndarray:
        return np.zeros(len(query), dtype=np.int64)


DIAGNOSTIC_KEYS = {
    "diagnostics/propagation_agreement",
    "diagnostics/propagation_margin",
    "diagnostics/corrected_share",
    "diagnostics/labeler_disagreement",
    "diagnostics/greedy_action_0",
    "diagnostics/greedy_action_1",
}


def test_icopro_logs_diagnostics_every_iteration(recording_logger):
    logger, writer = recording_logger
    model = ICoPro("MlpPolicy", cartpole_zero_proxy(), labeler=PreferringLabeler(), seed=0, **SMALL_ICOPRO)
    model.set_logger(logger)
    model.learn(600, log_interval=None)  # no episode-based dumps: only the one per iteration
    assert len(writer.records) == 3
    for record in writer.records:
        assert DIAGNOSTIC_KEYS | {"diagnostics/finetune_agreement"} <= record.keys()
        assert record["diagnostics/greedy_action_0"] + record["diagnostics/greedy_action_1"] == pytest.approx(1.0)
        assert 0.0 <= record["diagnostics/propagation_agreement"] <= 1.0
    # The logged fit is the model's own: recompute it at the end.
    fit = label_fit(model.q_net, model.labeled_buffer)
    assert fit is not None
    assert writer.records[-1]["diagnostics/propagation_agreement"] == pytest.approx(fit.agreement)
    # Each segment has one correction and the labeler disagrees wherever the agent did not take action 0.
    last = writer.records[-1]
    assert last["diagnostics/labeler_disagreement"] >= last["diagnostics/corrected_share"] > 0


def test_baselines_log_diagnostics_and_the_switch_turns_them_off(recording_logger):
    logger, writer = recording_logger
    model = DQfD("MlpPolicy", cartpole_zero_proxy(), labeler=PreferringLabeler(), seed=0, **_no_finetune(SMALL_ICOPRO))
    model.set_logger(logger)
    model.learn(400, log_interval=None)
    assert writer.keys >= DIAGNOSTIC_KEYS
    assert "diagnostics/finetune_agreement" not in writer.keys

    logger_off, writer_off = type(logger)(folder=None, output_formats=[type(writer)()]), None
    model = ICoPro(
        "MlpPolicy",
        cartpole_zero_proxy(),
        labeler=ScriptedLabeler(lambda q: Correction({})),
        seed=0,
        log_diagnostics=False,
        **SMALL_ICOPRO,
    )
    model.set_logger(logger_off)
    model.learn(400, log_interval=1)
    writer_off = logger_off.output_formats[0]
    assert not any(key.startswith("diagnostics/") for key in writer_off.keys)  # type: ignore[attr-defined]


def _no_finetune(params: dict) -> dict:
    return {key: value for key, value in params.items() if not key.startswith("finetune")}


def test_every_diagnostics_key_fits_sb3_stdout_logger():
    # SB3's human-readable output (verbose=1, rl-zoo3's train) refuses keys whose shortened names collide.
    output = io.StringIO()
    logger = Logger(folder=None, output_formats=[HumanOutputFormat(output)])
    env = gym.make("CartPole-v1")
    # Corrects the first state of every segment, and says "all good" to none: every kind of label is there.
    answers = iter([Correction({0: 0}), Correction({})] * 20)
    labeler = ScriptedLabeler(lambda query: next(answers))
    model = ICoPro("MlpPolicy", ProxyRewardWrapper(env, zero_reward), labeler=labeler, seed=0, **SMALL_ICOPRO)
    model.set_logger(logger)
    model.learn(400, log_interval=None)
    lines = output.getvalue().splitlines()
    shown = {line.strip("| ").split(" ")[0] for line in lines}
    expected = {f"{phase}_{name}" for phase in ("finetune", "propagation") for name in ("agreement", "margin")}
    expected |= {f"{key}_corrections" for key in expected} | {"propagation_agreement_all_good"}
    assert expected <= shown
    assert not [line for line in lines if "..." in line]  # nothing shortened
