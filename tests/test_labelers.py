"""Labelers on synthetic queries: the oracle's choice of states, noise, budgets, partial answers, checkpoints."""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import SMALL_ICOPRO, ScriptedLabeler, cartpole_zero_proxy

from sb3_icopro import ICoPro
from sb3_icopro.experts import CartPoleExpert, ScriptedExpert
from sb3_icopro.labelers import (
    BudgetedLabeler,
    Correction,
    InvalidCorrectionError,
    Labeler,
    NoisyLabeler,
    OracleLabeler,
    PartialLabeler,
    Query,
    algorithm_class,
    has_q_values,
    labels_added_by,
    q_values_of,
    validate_corrections,
)


def make_query(
    observations: np.ndarray,
    actions: Sequence[int],
    iteration: int = 1,
    segment_index: int = 0,
    action_names: Sequence[str] | None = None,
) -> Query:
    n = len(actions)
    return Query(
        observations=np.asarray(observations, dtype=np.float32),
        actions=np.asarray(actions, dtype=np.int64),
        rewards=np.zeros(n),
        infos=[{}] * n,
        iteration=iteration,
        segment_index=segment_index,
        buffer_positions=np.arange(n),
        action_names=action_names,
    )


def queries(n: int, length: int = 5, action_names: Sequence[str] | None = None) -> list[Query]:
    return [make_query(np.zeros((length, 4)), [0] * length, segment_index=i, action_names=action_names) for i in range(n)]


class QTablePolicy:
    """A policy whose Q-values are the observation itself (one column per action)."""

    def obs_to_tensor(self, observation: np.ndarray) -> tuple[th.Tensor, bool]:
        return th.as_tensor(np.asarray(observation)), True

    def q_net(self, observation: th.Tensor) -> th.Tensor:
        return observation


class QTableModel:
    policy = QTablePolicy()

    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        return np.asarray(observation).argmax(axis=1), None


class FixedActionModel:
    """No Q-values: always predicts the same action."""

    def __init__(self, action: int) -> None:
        self.action = action

    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        return np.full(len(observation), self.action), None


# ----------------------------------------------------------------------------------------------------- oracle
Q_TABLE = np.array(
    [
        [1.0, 0.0, 0.0],  # oracle 0; agent 0: nothing to correct
        [0.0, 3.0, 1.0],  # oracle 1; agent 2: q_diff 2
        [5.0, 0.0, 4.9],  # oracle 0; agent 2: q_diff 0.1
        [0.0, 0.0, 9.0],  # oracle 2; agent 0: q_diff 9
        [2.0, 2.0, 0.0],  # oracle 0 (first argmax); agent 1: q_diff 0, not a correction
    ]
)
AGENT = [0, 2, 2, 0, 1]


@pytest.mark.parametrize(
    ("per_segment", "expected"),
    [(1, {3: 2}), (2, {1: 1, 3: 2}), (3, {1: 1, 2: 0, 3: 2}), (None, {1: 1, 2: 0, 3: 2})],
)
def test_oracle_corrects_the_states_of_largest_q_diff(per_segment, expected):
    labeler = OracleLabeler(QTableModel(), corrections_per_segment=per_segment)
    (correction,) = labeler.label([make_query(Q_TABLE, AGENT)])
    assert dict(correction.actions) == expected


def test_oracle_says_all_good_when_it_agrees_and_without_q_values_takes_the_earliest_disagreements():
    (agree,) = OracleLabeler(QTableModel()).label([make_query(Q_TABLE, Q_TABLE.argmax(axis=1))])
    assert agree.all_good and not agree.skipped
    (first,) = OracleLabeler(FixedActionModel(2), corrections_per_segment=2).label([make_query(Q_TABLE, AGENT)])
    assert dict(first.actions) == {0: 2, 3: 2}


def test_oracle_with_its_own_vec_normalize_is_asked_about_normalised_observations():
    """Queries carry raw observations; an oracle trained under VecNormalize gets them normalised by its statistics."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    statistics = VecNormalize(DummyVecEnv([lambda: gym.make("CartPole-v1")]), training=False)
    statistics.obs_rms.mean = np.array([0.0, 10.0, 0.0, 0.0])
    statistics.obs_rms.var = np.ones(4)
    raw = np.array([[1.0, 2.0, 0.0, 0.0], [5.0, 1.0, 0.0, 0.0], [0.0, 0.0, 3.0, 1.0]])  # normalised: action 1 sinks
    query = make_query(raw, [1, 1, 1])
    (on_raw,) = OracleLabeler(QTableModel(), corrections_per_segment=None).label([query])
    (on_normalised,) = OracleLabeler(QTableModel(), corrections_per_segment=None, vec_normalize=statistics).label([query])
    assert dict(on_raw.actions) == {1: 0, 2: 2}
    assert dict(on_normalised.actions) == {0: 0, 1: 0, 2: 2}
    np.testing.assert_array_equal(query.observations, raw.astype(np.float32))  # the query itself is left as it was
    statistics.close()


def test_oracle_over_a_scripted_expert():
    observations = np.array([[0, 0, 0.1, 0], [0, 0, -0.1, 0], [0, 0, 0.1, 0]])
    (correction,) = OracleLabeler(CartPoleExpert(), corrections_per_segment=None).label([make_query(observations, [1, 1, 0])])
    assert dict(correction.actions) == {1: 0, 2: 1}


class ValueTableExpert(ScriptedExpert):
    """A scripted expert whose action values are the observation itself; counts the states it evaluates."""

    def __init__(self) -> None:
        self.evaluated = 0

    def act(self, observation, info):
        return int(np.argmax(observation))

    def action_values(self, observation, info):
        self.evaluated += 1
        return np.asarray(observation, dtype=np.float64)

    def act_with_values(self, observation, info):
        values = self.action_values(observation, info)
        return int(np.argmax(values)), values


# Q_TABLE and AGENT disagree at steps 1 (q_diff 2), 2 (0.1), 3 (9) and 4 (a tie, q_diff 0): the earliest rule takes
# 1, then 2, then 4; the q_diff rule 3, then 1, then 2, never 4.
@pytest.mark.parametrize(
    ("correct_by", "per_segment", "expected"),
    [
        ("q_diff", 1, {3: 2}),
        ("q_diff", 2, {1: 1, 3: 2}),
        ("q_diff", None, {1: 1, 2: 0, 3: 2}),
        ("earliest", 1, {1: 1}),
        ("earliest", 2, {1: 1, 2: 0}),
        ("earliest", None, {1: 1, 2: 0, 3: 2, 4: 0}),
    ],
)
def test_oracle_over_a_scripted_expert_with_values_follows_correct_by(correct_by, per_segment, expected):
    labeler = OracleLabeler(ValueTableExpert(), corrections_per_segment=per_segment, correct_by=correct_by)
    (correction,) = labeler.label([make_query(Q_TABLE, AGENT)])
    assert dict(correction.actions) == expected


@pytest.mark.parametrize("correct_by", ["q_diff", "earliest"])
def test_oracle_action_values_whatever_its_rule_asked_once_per_query(correct_by):
    expert = ValueTableExpert()
    query = make_query(Q_TABLE, AGENT)
    for model in (QTableModel(), expert):
        labeler = OracleLabeler(model, correct_by=correct_by)
        assert labeler.has_action_values and has_q_values(model)
        labeler.label([query])
        np.testing.assert_allclose(labeler.action_values(query), Q_TABLE, rtol=1e-6)
    evaluated = expert.evaluated
    np.testing.assert_allclose(labeler.action_values(query), Q_TABLE, rtol=1e-6)
    assert expert.evaluated == evaluated  # the second time from the labeler's cache
    for model in (CartPoleExpert(), FixedActionModel(0)):
        assert not OracleLabeler(model).has_action_values and not has_q_values(model)
    with pytest.raises(ValueError, match="has no action values"):
        OracleLabeler(FixedActionModel(0)).action_values(query)


def test_oracle_correct_by_applies_to_q_values_and_falls_back_to_earliest_without_values():
    (earliest,) = OracleLabeler(QTableModel(), correct_by="earliest").label([make_query(Q_TABLE, AGENT)])
    assert dict(earliest.actions) == {1: 1}
    # A scripted expert without values: q_diff cannot be computed, so the earliest disagreements are corrected.
    observations = np.array([[0, 0, 0.1, 0], [0, 0, -0.1, 0], [0, 0, 0.1, 0]])
    for correct_by in ("q_diff", "earliest"):
        (correction,) = OracleLabeler(CartPoleExpert(), correct_by=correct_by).label([make_query(observations, [1, 1, 0])])
        assert dict(correction.actions) == {1: 0}


def test_oracle_rejects_an_unknown_correct_by():
    with pytest.raises(ValueError, match=r"correct_by must be one of \('q_diff', 'earliest'\).*'largest'"):
        OracleLabeler(QTableModel(), correct_by="largest")


def test_q_values_of_a_scripted_expert():
    np.testing.assert_array_equal(q_values_of(ValueTableExpert(), Q_TABLE), Q_TABLE)
    assert q_values_of(ValueTableExpert(), Q_TABLE[:1]).shape == (1, 3)
    assert q_values_of(CartPoleExpert(), np.zeros((3, 4))) is None
    actions, values = ValueTableExpert().predict_with_values(Q_TABLE)
    np.testing.assert_array_equal(actions, Q_TABLE.argmax(axis=1))
    np.testing.assert_array_equal(values, Q_TABLE)
    actions, values = CartPoleExpert().predict_with_values(np.zeros((3, 4)))
    assert actions.shape == (3,) and values is None


def test_preferred_actions():
    query = make_query(Q_TABLE, AGENT)
    oracle = OracleLabeler(QTableModel())
    # Step 4 is a tie (the oracle values the agent's action 1 as highly as its own 0): the agent's action stands.
    np.testing.assert_array_equal(oracle.preferred_actions(query), [0, 1, 0, 2, 1])
    # Without values (correct_by="earliest" asks for none) every differing action is a disagreement.
    strict = OracleLabeler(QTableModel(), correct_by="earliest")
    np.testing.assert_array_equal(strict.preferred_actions(query), [0, 1, 0, 2, 0])
    # Wrappers say what their base thinks: no noise, whatever the budget.
    noisy = NoisyLabeler(oracle, 1.0, n_actions=3, seed=0)
    np.testing.assert_array_equal(noisy.preferred_actions(query), [0, 1, 0, 2, 1])
    spent = BudgetedLabeler(PartialLabeler(noisy, 0.0), max_labels=0)
    np.testing.assert_array_equal(spent.preferred_actions(query), [0, 1, 0, 2, 1])
    np.testing.assert_array_equal(OracleLabeler(CartPoleExpert()).preferred_actions(queries(1)[0]), [0] * 5)
    assert ScriptedLabeler(lambda q: Correction()).preferred_actions(query) is None
    assert NoisyLabeler(ScriptedLabeler(lambda q: Correction()), 0.5, n_actions=3).preferred_actions(query) is None


def test_preferred_actions_after_label_do_not_ask_the_oracle_again():
    expert = ValueTableExpert()
    oracle = OracleLabeler(expert)
    batch = [make_query(Q_TABLE, AGENT, segment_index=i) for i in range(3)]
    oracle.label(batch)
    assert expert.evaluated == 3 * len(Q_TABLE)  # actions and values from one evaluation per state
    for query in batch:
        np.testing.assert_array_equal(oracle.preferred_actions(query), [0, 1, 0, 2, 1])
    assert expert.evaluated == 3 * len(Q_TABLE)
    # A query with the same key but other states (a new run, a test) is not mistaken for the cached one.
    other = make_query(Q_TABLE[::-1], AGENT, segment_index=0)
    np.testing.assert_array_equal(oracle.preferred_actions(other), [0, 2, 0, 1, 0])
    # Queries sharing a key within one batch each get their own answer.
    first, second = oracle.label([make_query(Q_TABLE, AGENT), make_query(Q_TABLE[::-1], AGENT)])
    assert dict(first.actions) == {3: 2} and dict(second.actions) == {3: 1}


# ------------------------------------------------------------------------------------------------------ noise
def test_noisy_labeler_replaces_corrections_at_the_given_rate():
    n_queries, prob, n_actions = 4000, 0.3, 4
    labeler = NoisyLabeler(ScriptedLabeler(lambda q: Correction({0: 1})), prob, n_actions=n_actions, seed=0)
    answers = labeler.label(queries(n_queries))
    actions = np.array([answer.actions[0] for answer in answers])
    # A replacement is uniform over all actions, so it changes the action with probability 3/4.
    changed = np.mean(actions != 1)
    assert abs(changed - prob * (n_actions - 1) / n_actions) < 0.03
    assert abs(labeler.n_replaced / n_queries - prob) < 0.03
    counts = np.bincount(actions[actions != 1], minlength=n_actions)
    assert counts[1] == 0 and all(abs(count / counts.sum() - 1 / 3) < 0.05 for count in counts[[0, 2, 3]])


def test_noisy_labeler_edges():
    base = ScriptedLabeler(lambda q: Correction({0: 1, 2: 1}) if q.segment_index % 3 == 0 else Correction())
    assert NoisyLabeler(base, 0.0, n_actions=3).label(queries(6)) == base.label(queries(6))
    always = NoisyLabeler(base, 1.0, n_actions=3, seed=1).label(queries(300))
    replaced = [a for answer in always if not answer.all_good for a in answer.actions.values()]
    assert set(replaced) == {0, 1, 2}
    assert all(answer.all_good for i, answer in enumerate(always) if i % 3)
    # The number of actions comes from the queries' action names when not given.
    named = NoisyLabeler(base, 1.0, seed=0).label(queries(30, action_names=["a", "b"]))
    assert {a for answer in named for a in answer.actions.values()} <= {0, 1}
    counted = [dataclasses.replace(query, n_actions=3, action_names=["a", "b"]) for query in queries(60)]
    assert {a for answer in NoisyLabeler(base, 1.0, seed=0).label(counted) for a in answer.actions.values()} == {0, 1, 2}
    with pytest.raises(ValueError, match="n_actions"):
        NoisyLabeler(base, 0.5).label(queries(1))
    with pytest.raises(ValueError, match="random_action_prob"):
        NoisyLabeler(base, 1.5, n_actions=2)
    skip = NoisyLabeler(ScriptedLabeler(lambda q: Correction(skipped=True)), 1.0, n_actions=2).label(queries(3))
    assert all(answer.skipped for answer in skip)
    seeded = [NoisyLabeler(base, 0.5, n_actions=3, seed=7).label(queries(30)) for _ in range(2)]
    assert seeded[0] == seeded[1]


# ----------------------------------------------------------------------------------------------------- budget
def test_budgeted_labeler_stops_at_the_budget_and_says_so(caplog):
    answers = iter([Correction({0: 1, 1: 1}), Correction(), Correction({3: 1}), Correction({0: 1, 2: 1, 4: 1})])
    base = ScriptedLabeler(lambda q: next(answers))
    labeler = BudgetedLabeler(base, max_labels=10)
    # Segments of 5 steps: 2 corrections, then "all good" (5 labels), then 1, then 3 that only 2 fit in.
    with caplog.at_level(logging.WARNING):
        first = labeler.label(queries(2))
        assert not caplog.records
        second = labeler.label(queries(2))
        assert labeler.remaining == 0 and labeler.spent
        third = labeler.label(queries(3))
    assert first == [Correction({0: 1, 1: 1}), Correction()]
    assert second == [Correction({3: 1}), Correction({0: 1, 2: 1})]
    assert third == [Correction(skipped=True)] * 3
    assert len(base.seen) == 4  # the base is not asked once the budget is spent
    assert labeler.n_labels == 10
    assert sum(labels_added_by(q, a) for q, a in zip(queries(7), first + second + third, strict=True)) == 10
    assert len(caplog.records) == 1 and "budget of 10 labels is spent" in caplog.records[0].getMessage()


def test_budgeted_labeler_skips_an_all_good_answer_that_does_not_fit():
    base = ScriptedLabeler(lambda q: Correction() if q.segment_index == 0 else Correction({1: 0}))
    labeler = BudgetedLabeler(base, max_labels=3)
    assert labeler.label(queries(3)) == [Correction(skipped=True), Correction({1: 0}), Correction({1: 0})]
    assert labeler.remaining == 1 and labeler.n_skipped == 1
    assert BudgetedLabeler(base, max_labels=0).label(queries(2)) == [Correction(skipped=True)] * 2


# ---------------------------------------------------------------------------------------------------- partial
def test_partial_labeler_answers_a_fraction_and_asks_the_base_only_about_those():
    base = ScriptedLabeler(lambda q: Correction({0: 1}))
    labeler = PartialLabeler(base, answer_prob=0.25, seed=0)
    answers = labeler.label(queries(2000))
    answered = [not answer.skipped for answer in answers]
    assert abs(np.mean(answered) - 0.25) < 0.03
    assert len(base.seen) == sum(answered) == labeler.n_answered
    assert [q.segment_index for q in base.seen] == [i for i, a in enumerate(answered) if a]
    assert all(answer == Correction({0: 1}) for answer in answers if not answer.skipped)
    assert all(a.skipped for a in PartialLabeler(base, 0.0).label(queries(5)))
    assert not any(a.skipped for a in PartialLabeler(base, 1.0).label(queries(5)))


def test_wrappers_compose_and_check_the_base():
    class Short(Labeler):
        def label(self, queries):
            return []

    with pytest.raises(InvalidCorrectionError, match="0 answers to 2"):
        NoisyLabeler(Short(), 0.1, n_actions=2).label(queries(2))
    with pytest.raises(TypeError):
        NoisyLabeler(object(), 0.1)  # type: ignore[arg-type]
    labeler = BudgetedLabeler(PartialLabeler(NoisyLabeler(OracleLabeler(CartPoleExpert()), 0.1, n_actions=2), 0.5), 50)
    assert labeler.name == (
        "BudgetedLabeler(max_labels=50, PartialLabeler(answer_prob=0.5, NoisyLabeler(random_action_prob=0.1, "
        "OracleLabeler(CartPoleExpert))))"
    )
    answers = labeler.label(queries(20))
    validate_corrections(queries(20), answers, n_actions=2)


def test_skipped_correction_contract():
    assert Correction(skipped=True).all_good is False
    with pytest.raises(ValueError, match="skipped"):
        Correction({0: 1}, skipped=True)


def test_icopro_adds_no_label_for_a_skipped_answer(recording_logger):
    logger, writer = recording_logger
    answers = iter([Correction(skipped=True), Correction(), Correction({0: 1}), Correction(skipped=True)] * 2)
    model = ICoPro(
        "MlpPolicy", cartpole_zero_proxy(), labeler=ScriptedLabeler(lambda q: next(answers)), seed=0, **SMALL_ICOPRO
    )
    model.set_logger(logger)
    model.learn(400, log_interval=1)
    assert len(model.labeled_buffer) == 2 * (10 + 1)
    assert model.n_queried_labels == 22
    assert set(writer.values("labels/skipped_segments")) == {2}


# ------------------------------------------------------------------------------------------------ checkpoints
def test_algorithm_names():
    from sb3_contrib import QRDQN
    from stable_baselines3 import DQN, PPO

    assert algorithm_class("dqn") is DQN and algorithm_class("QR-DQN") is QRDQN and algorithm_class("Ppo") is PPO
    with pytest.raises(ValueError, match="Unknown algorithm"):
        algorithm_class("dqn2")


@pytest.mark.parametrize("algo", ["dqn", "qrdqn"])
def test_oracle_from_checkpoint(tmp_path, algo):
    env = gym.make("CartPole-v1")
    model = algorithm_class(algo)("MlpPolicy", env, learning_starts=100, policy_kwargs={"net_arch": [16]}, seed=0)
    model.learn(300)
    model.save(tmp_path / "expert.zip")
    labeler = OracleLabeler.from_checkpoint(tmp_path / "expert.zip", algo=algo, corrections_per_segment=None)
    assert type(labeler.model) is type(model) and labeler.model.device == th.device("cpu")
    observations = np.random.default_rng(0).normal(size=(50, 4)).astype(np.float32)
    greedy = model.predict(observations, deterministic=True)[0]
    (correction,) = labeler.label([make_query(observations, 1 - greedy)])
    q_values = q_values_of(model, observations)
    steps = np.arange(50)
    q_diff = q_values[steps, greedy] - q_values[steps, 1 - greedy]
    assert dict(correction.actions) == {int(step): int(greedy[step]) for step in steps[q_diff > 0]}
    assert len(correction.actions) > 40
    with pytest.raises(FileNotFoundError):
        OracleLabeler.from_checkpoint(tmp_path / "missing.zip")


def test_learn_tells_the_labeler_that_training_ended_through_its_wrappers(tmp_path):
    from sb3_icopro.labelers import LabelStore, RecordedLabeler

    class Spy(ScriptedLabeler):
        ended = 0

        def training_ended(self) -> None:
            self.ended += 1

    spy = Spy(lambda query: Correction())
    store = LabelStore(tmp_path / "s.sqlite", run_id="r")
    store.record([make_query(np.zeros((3, 4)), [0, 1, 0])], [Correction()], "earlier")
    labeler = RecordedLabeler(store, run_id="r", fallback=NoisyLabeler(spy, 0.1, seed=0))
    model = ICoPro("MlpPolicy", cartpole_zero_proxy(), labeler=labeler, seed=0, **SMALL_ICOPRO)
    model.learn(total_timesteps=200)
    assert spy.seen and spy.ended == 1  # once, when learn() returned
    model.learn(total_timesteps=200)
    assert spy.ended == 2


def test_a_correction_says_its_status_and_the_steps_it_labels():
    corrected = Correction({np.int64(4): 1, 1: 0})
    assert [c.status for c in (corrected, Correction(), Correction(skipped=True))] == ["corrected", "all_good", "skipped"]
    assert corrected.labeled_steps(6) == [1, 4] and all(type(step) is int for step in corrected.labeled_steps(6))
    assert Correction().labeled_steps(3) == [0, 1, 2] and Correction(skipped=True).labeled_steps(3) == []
    assert [c.n_labels(6) for c in (corrected, Correction(), Correction(skipped=True))] == [2, 6, 0]
