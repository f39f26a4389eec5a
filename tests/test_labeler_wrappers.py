"""The wrappers that err as people do (Boltzmann, late, biased, skipping, inconsistent) on constructed queries, in the
label store, in a saved model's run, and built from zoo specs."""

from __future__ import annotations

import dataclasses
import logging
import pathlib
import re
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import yaml
from conftest import SMALL_ICOPRO, ScriptedLabeler, cartpole_zero_proxy
from stable_baselines3 import DQN
from test_labelers import QTableModel, make_query

from sb3_icopro import ICoPro
from sb3_icopro.configs import config_path
from sb3_icopro.experts import CartPoleExpert
from sb3_icopro.labelers import (
    BiasedLabeler,
    BoltzmannLabeler,
    Correction,
    InconsistentLabeler,
    LabelerWrapper,
    LabelStore,
    LateLabeler,
    NoisyLabeler,
    OracleLabeler,
    Query,
    SkippingLabeler,
    validate_corrections,
    value_gaps,
)
from sb3_icopro.zoo.specs import build_from_spec


def valued_query(values: list[list[float]], agent: list[int], segment_index: int = 0) -> Query:
    """A query whose observations are the oracle's values (see :class:`QTableModel`)."""
    return make_query(np.asarray(values), agent, segment_index=segment_index)


def every_state_corrected() -> OracleLabeler:
    return OracleLabeler(QTableModel(), corrections_per_segment=None)


def softmax(values: list[float], temperature: float) -> np.ndarray:
    weights = np.exp(np.asarray(values) / temperature)
    return weights / weights.sum()


def drawn_actions(labeler: LabelerWrapper, queries: list[Query]) -> np.ndarray:
    return np.array([action for answer in labeler.label(queries) for action in answer.actions.values()])


# -------------------------------------------------------------------------------------------------- Boltzmann
@pytest.mark.parametrize("temperature", [0.5, 2.0])
def test_boltzmann_draws_corrections_from_the_softmax_of_the_values(temperature):
    row = [2.0, 1.0, 0.0]
    queries = [valued_query([row] * 50, [2] * 50, segment_index=i) for i in range(80)]
    labeler = BoltzmannLabeler(every_state_corrected(), temperature=temperature, seed=0)
    actions = drawn_actions(labeler, queries)
    assert len(actions) == 4000
    frequencies = np.bincount(actions, minlength=3) / len(actions)
    np.testing.assert_allclose(frequencies, softmax(row, temperature), atol=0.03)
    assert labeler.n_changed == int((actions != 0).sum())


def test_boltzmann_errs_where_actions_are_nearly_equal_and_not_where_one_is_far_better():
    close, clear = [1.0, 0.95, -5.0], [3.0, 0.0, -5.0]
    queries = [valued_query([close, clear] * 20, [2] * 40, segment_index=i) for i in range(50)]
    answers = BoltzmannLabeler(every_state_corrected(), temperature=0.5, seed=1).label(queries)
    wrong_close = np.mean([a.actions[s] != 0 for a in answers for s in a.actions if s % 2 == 0])
    wrong_clear = np.mean([a.actions[s] != 0 for a in answers for s in a.actions if s % 2 == 1])
    assert wrong_close > 0.35 and wrong_clear < 0.02


def test_boltzmann_is_reproducible_keeps_the_base_at_zero_temperature_and_passes_all_good_and_skipped():
    queries = [valued_query([[1.0, 0.8, 0.9]] * 10, [1] * 10, segment_index=i) for i in range(5)]
    first = BoltzmannLabeler(every_state_corrected(), 1.0, seed=7).label(queries)
    assert first == BoltzmannLabeler(every_state_corrected(), 1.0, seed=7).label(queries)
    assert first != BoltzmannLabeler(every_state_corrected(), 1.0, seed=8).label(queries)
    assert BoltzmannLabeler(every_state_corrected(), 0.0).label(queries) == every_state_corrected().label(queries)
    agreeing = valued_query([[1.0, 0.0, 0.0]] * 4, [0] * 4)
    assert BoltzmannLabeler(every_state_corrected(), 5.0, seed=0).label([agreeing]) == [Correction()]


def test_boltzmann_reads_values_through_other_wrappers_and_fails_at_construction_without_them():
    chained = BoltzmannLabeler(NoisyLabeler(every_state_corrected(), 0.0, n_actions=3), 0.5, seed=0)
    query = valued_query([[1.0, 0.0, 0.0], [0.0, 0.0, 3.0]], [2, 0])
    np.testing.assert_array_equal(chained.action_values(query), query.observations)
    validate_corrections([query], chained.label([query]), n_actions=3)
    for base, shown in [
        (OracleLabeler(CartPoleExpert()), "OracleLabeler(CartPoleExpert)"),
        (ScriptedLabeler(None), "ScriptedLabeler"),
    ]:
        with pytest.raises(ValueError, match=f"needs a labeler with action values .* {re.escape(shown)} has none"):
            BoltzmannLabeler(base, 0.5)
    with pytest.raises(ValueError, match="temperature must be"):
        BoltzmannLabeler(every_state_corrected(), -1.0)


def test_boltzmann_on_action_vectors_adds_noise_scaled_by_the_temperature_within_the_bounds():
    box = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    query = Query(
        observations=np.zeros((2000, 3), np.float32),
        actions=np.full((2000, 2), 0.5),
        rewards=np.zeros(2000),
        infos=[{}] * 2000,
        iteration=1,
        segment_index=0,
        buffer_positions=np.arange(2000),
    )
    base = ScriptedLabeler(lambda q: Correction({step: np.zeros(2, np.float32) for step in range(len(q))}))
    (answer,) = BoltzmannLabeler(base, 0.2, action_space=box, seed=0).label([query])
    actions = np.stack(list(answer.actions.values()))
    np.testing.assert_allclose(actions.std(axis=0), 0.2, rtol=0.1)  # 0.2 of the half-width, 1
    np.testing.assert_allclose(actions.mean(axis=0), 0.0, atol=0.03)
    (wide,) = BoltzmannLabeler(base, 5.0, action_space=box, seed=0).label([query])
    validate_corrections([query], [wide], action_space=box)
    with pytest.raises(ValueError, match=r"the query.s actions are discrete; pass action_space=\.\.\. exactly for a Box"):
        BoltzmannLabeler(ScriptedLabeler(lambda q: Correction({0: 1})), 0.5, action_space=box).label(
            [make_query(np.zeros((3, 2)), [0] * 3)]
        )


# ------------------------------------------------------------------------------------------------------- late
def test_late_corrections_land_k_steps_later_and_past_the_segment_end_are_dropped(caplog):
    base = ScriptedLabeler(lambda q: Correction({0: 1, 3: 2, 8: 1}) if q.segment_index == 0 else Correction({9: 1}))
    labeler = LateLabeler(base, delay=2)
    with caplog.at_level(logging.INFO, logger="sb3_icopro.labelers.human"):
        shifted, emptied = labeler.label([make_query(np.zeros((10, 2)), [0] * 10, segment_index=i) for i in range(2)])
    # The correction meant for the segment's first state is kept, on step 2; the one meant for step 8 would land on 10.
    assert shifted == Correction({2: 1, 5: 2})
    assert emptied.skipped and not emptied.all_good  # its only correction fell past the end: no label, not "all good"
    assert (labeler.n_shifted, labeler.n_dropped, labeler.n_emptied) == (2, 2, 1)
    assert "dropped 2 corrections" in caplog.text
    assert LateLabeler(base, delay=0).label([make_query(np.zeros((10, 2)), [0] * 10)]) == [Correction({0: 1, 3: 2, 8: 1})]
    for passing in (Correction(), Correction(skipped=True)):
        assert LateLabeler(ScriptedLabeler(lambda q, a=passing: a), 3).label([make_query(np.zeros((4, 2)), [0] * 4)]) == [
            passing
        ]


def test_late_drawn_delays_stay_in_range_and_a_collision_keeps_the_later_states_correction():
    base = ScriptedLabeler(lambda q: Correction({3: 1, 4: 2}))
    labeler = LateLabeler(base, delay=[0, 1], seed=0)
    answers = labeler.label([make_query(np.zeros((8, 2)), [0] * 8, segment_index=i) for i in range(400)])
    outcomes = [dict(answer.actions) for answer in answers]
    possible = [{3: 1, 4: 2}, {3: 1, 5: 2}, {4: 2}, {4: 1, 5: 2}]  # delays (0, 0), (0, 1), (1, 0), (1, 1)
    assert all(outcome in possible for outcome in outcomes)
    assert all(outcomes.count(outcome) > 50 for outcome in possible)
    assert labeler.n_dropped == outcomes.count({4: 2})
    assert outcomes == [
        dict(a.actions) for a in LateLabeler(base, [0, 1], seed=0).label([make_query(np.zeros((8, 2)), [0] * 8)] * 400)
    ]
    for bad in (-1, [2, 1], [1, 2, 3], 1.5, True):
        with pytest.raises(ValueError, match="delay must be"):
            LateLabeler(base, bad)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------------------------------- biased
def test_biased_answers_the_preferred_action_only_where_the_value_gap_is_small():
    values = [[1.0, 0.9, 0.0], [5.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 2.0]]
    np.testing.assert_allclose(value_gaps(np.asarray(values)), [0.1, 5.0, 0.0, 2.0])
    labeler = BiasedLabeler(every_state_corrected(), preferred_action=1, min_gap=0.5)
    (answer,) = labeler.label([valued_query(values, [2, 2, 1, 0])])
    # States 0 and 1 are corrected to 0 by the oracle; only state 0 is unsure. State 2 is a tie, so no correction.
    assert answer == Correction({0: 1, 1: 0, 3: 2}) and labeler.n_unsure == 1
    assert labeler.label([valued_query(values, [0, 0, 2, 2])]) == [Correction()]  # all good stays all good


def test_biased_by_chance_needs_no_values_and_is_reproducible():
    base = ScriptedLabeler(lambda q: Correction({step: 2 for step in range(len(q))}))
    queries = [make_query(np.zeros((20, 2)), [0] * 20, segment_index=i) for i in range(100)]
    labeler = BiasedLabeler(base, preferred_action=0, unsure_prob=0.3, seed=0)
    actions = drawn_actions(labeler, queries)
    assert set(actions) == {0, 2} and abs(np.mean(actions == 0) - 0.3) < 0.03
    np.testing.assert_array_equal(actions, drawn_actions(BiasedLabeler(base, 0, unsure_prob=0.3, seed=0), queries))
    vector = BiasedLabeler(base, preferred_action=[-1.0, 0.0], unsure_prob=1.0)
    np.testing.assert_array_equal(vector.preferred_action, [-1.0, 0.0])
    with pytest.raises(ValueError, match="never unsure"):
        BiasedLabeler(base, 0)
    with pytest.raises(ValueError, match="needs a labeler with action values"):
        BiasedLabeler(base, 0, min_gap=0.5)
    with pytest.raises(ValueError, match="discrete actions only"):
        BiasedLabeler(every_state_corrected(), [0.0, 1.0], min_gap=0.5)
    with pytest.raises(ValueError, match="not one of 3 actions"):
        BiasedLabeler(base, 5, unsure_prob=1.0).label([dataclasses.replace(queries[0], n_actions=3)])


# --------------------------------------------------------------------------------------------------- skipping
def test_skipping_leaves_segments_unanswered_and_the_store_keeps_them_as_skipped(tmp_path):
    base = ScriptedLabeler(lambda q: Correction({1: 1}) if q.segment_index % 2 else Correction())
    labeler = SkippingLabeler(base, skip_prob=0.4, seed=0)
    queries = [make_query(np.full((5, 2), i, np.float32), [0] * 5, segment_index=i) for i in range(500)]
    answers = labeler.label(queries)
    skipped = [answer.skipped for answer in answers]
    assert abs(np.mean(skipped) - 0.4) < 0.05 and labeler.n_skipped == sum(skipped)
    assert [q.segment_index for q in base.seen] == [i for i, skip in enumerate(skipped) if not skip]  # never shown
    assert skipped == [a.skipped for a in SkippingLabeler(base, 0.4, seed=0).label(queries)]
    path = tmp_path / "labels.sqlite"
    with LabelStore(path, run_id="r") as store:
        store.record(queries, answers, labeler_name=labeler.name)
    store = LabelStore(path, run_id="r")
    for query, answer in zip(queries, answers, strict=True):
        stored = store.answer("r", query.iteration, query.segment_index)
        assert stored is not None and stored.correction == answer and stored.labeler_name == labeler.name
        assert stored.correction.skipped == answer.skipped and stored.correction.all_good == answer.all_good
    labeled_segments = {label.segment_index for label in store.labels("r")}
    assert labeled_segments == {i for i, answer in enumerate(answers) if not answer.skipped}
    assert labeler.name == "SkippingLabeler(skip_prob=0.4, seed=0, ScriptedLabeler)"


def test_skipping_by_value_gap_skips_the_segments_too_close_to_call():
    close = valued_query([[1.0, 0.95, 0.0]] * 3, [2] * 3, segment_index=0)
    clear = valued_query([[1.0, 0.95, 0.0], [4.0, 0.0, 0.0], [1.0, 0.95, 0.0]], [2] * 3, segment_index=1)
    labeler = SkippingLabeler(every_state_corrected(), min_gap=0.5)
    skipped, answered = labeler.label([close, clear])
    assert skipped.skipped and answered == Correction({0: 0, 1: 0, 2: 0})
    with pytest.raises(ValueError, match="never skips"):
        SkippingLabeler(every_state_corrected())
    with pytest.raises(ValueError, match=r"SkippingLabeler needs a labeler with action values .*ScriptedLabeler has none"):
        SkippingLabeler(ScriptedLabeler(None), min_gap=0.5)
    with pytest.raises(ValueError, match="skip_prob must lie in"):
        SkippingLabeler(every_state_corrected(), skip_prob=1.5)


# ----------------------------------------------------------------------------------------------- inconsistent
def test_inconsistent_answers_a_repeated_state_differently_with_the_stated_probability():
    base = ScriptedLabeler(lambda q: Correction({step: 0 for step in range(len(q))}))
    same = [make_query(np.ones((100, 2)), [1] * 100, segment_index=i) for i in range(40)]
    labeler = InconsistentLabeler(base, change_prob=0.3, n_actions=4, seed=0)
    actions = drawn_actions(labeler, same)
    assert actions[0] == 0  # the first answer to the state is the base's
    later = actions[1:]
    assert abs(np.mean(later != 0) - 0.3) < 0.03 and labeler.n_changed == int((later != 0).sum())
    assert labeler.n_repeats == len(later) and len(labeler.first_answers) == 1
    changed = np.bincount(later[later != 0], minlength=4)[1:] / (later != 0).sum()
    np.testing.assert_allclose(changed, 1 / 3, atol=0.05)  # uniform among the other actions
    distinct = [
        make_query(np.arange(200, dtype=np.float32).reshape(100, 2) + 1000 * i, [1] * 100, segment_index=i) for i in range(10)
    ]
    fresh = InconsistentLabeler(base, change_prob=1.0, n_actions=4, seed=0)
    assert set(drawn_actions(fresh, distinct)) == {0} and fresh.n_repeats == 0  # new states keep the base's answer
    np.testing.assert_array_equal(actions, drawn_actions(InconsistentLabeler(base, 0.3, n_actions=4, seed=0), same))
    with pytest.raises(ValueError, match="change_prob must lie in"):
        InconsistentLabeler(base, 2.0)


# -------------------------------------------------------------------------------- provenance: store and model
@pytest.mark.slow
def test_the_store_records_the_wrapper_chain_with_its_parameters_before_and_after_a_save_load_round_trip(tmp_path):
    oracle = OracleLabeler(DQN("MlpPolicy", cartpole_zero_proxy(), seed=0))
    labeler = LateLabeler(BoltzmannLabeler(oracle, temperature=0.5, seed=0), delay=1)
    assert labeler.name == "LateLabeler(delay=1, BoltzmannLabeler(temperature=0.5, seed=0, OracleLabeler(DQN)))"
    path = tmp_path / "labels.sqlite"
    model = ICoPro(
        "MlpPolicy", cartpole_zero_proxy(), labeler=labeler, label_store=LabelStore(path, run_id="a"), seed=0, **SMALL_ICOPRO
    )
    model.learn(400)
    model.save(tmp_path / "model")
    loaded = ICoPro.load(
        tmp_path / "model", env=cartpole_zero_proxy(), labeler=labeler, label_store=LabelStore(path, run_id="a")
    )
    assert len(loaded.labeled_buffer) == len(model.labeled_buffer) > 0
    loaded.learn(200, reset_num_timesteps=False)
    answers = list(LabelStore(path, run_id="a").answers("a"))
    assert {answer.iteration for answer in answers} == {1, 2, 3}
    assert {answer.labeler_name for answer in answers} == {labeler.name}
    assert {label.labeler_name for label in LabelStore(path, run_id="a").labels("a")} == {labeler.name}


# ---------------------------------------------------------------------------------------------------- specs
def zoo_labeler(env_id: str) -> dict[str, Any]:
    return yaml.safe_load(config_path("icopro").read_text())[env_id]["labeler"]


SPECS = {
    "BoltzmannLabeler": {"temperature": 0.5, "seed": 0},
    "LateLabeler": {"delay": [1, 3], "seed": 0},
    "BiasedLabeler": {"preferred_action": 1, "min_gap": 0.1, "unsure_prob": 0.05, "seed": 0},
    "SkippingLabeler": {"skip_prob": 0.2, "min_gap": 0.01, "seed": 0},
    "InconsistentLabeler": {"change_prob": 0.2, "n_actions": 5, "seed": 0},
}


@pytest.mark.parametrize("wrapper", sorted(SPECS))
def test_each_wrapper_builds_from_a_zoo_labeler_spec(wrapper):
    base = zoo_labeler("sb3_icopro/HighwayFastProxy-v0")  # a scripted driver with action values
    labeler = build_from_spec({"class": f"sb3_icopro.labelers.{wrapper}", "kwargs": {"base": base, **SPECS[wrapper]}})
    assert type(labeler).__name__ == wrapper and labeler.name.startswith(f"{wrapper}(")
    assert labeler.name.endswith("OracleLabeler(HighwayExpert))")
    for key, value in SPECS[wrapper].items():
        if key != "n_actions":
            assert f"{key}={tuple(value) if isinstance(value, list) else value!r}" in labeler.name


def test_bad_wrapper_specs_say_what_is_wrong():
    highway, cartpole = zoo_labeler("sb3_icopro/HighwayFastProxy-v0"), zoo_labeler("sb3_icopro/CartPoleZeroProxy-v1")

    def build(wrapper: str, base: dict[str, Any], **kwargs: Any) -> Any:
        return build_from_spec({"class": f"sb3_icopro.labelers.{wrapper}", "kwargs": {"base": base, **kwargs}})

    with pytest.raises(ValueError, match=r"needs a labeler with action values .*OracleLabeler\(CartPoleExpert\) has none"):
        build("BoltzmannLabeler", cartpole, temperature=0.5)
    with pytest.raises(ValueError, match="temperature must be a finite number >= 0, got -1"):
        build("BoltzmannLabeler", highway, temperature=-1)
    with pytest.raises(ValueError, match=r"temperature must be a number, got '0\.5'"):
        build("BoltzmannLabeler", highway, temperature="0.5")
    with pytest.raises(TypeError, match="unexpected keyword argument 'temp'"):
        build("BoltzmannLabeler", highway, temp=0.5)
    with pytest.raises(ValueError, match=r"delay must be an int >= 0 or \[low, high\]"):
        build("LateLabeler", cartpole, delay=[3, 1])
    with pytest.raises(ValueError, match="preferred_action must be an action index >= 0"):
        build("BiasedLabeler", cartpole, preferred_action=-1, unsure_prob=0.5)
    with pytest.raises(ValueError, match="skip_prob must lie in"):
        build("SkippingLabeler", cartpole, skip_prob=2)
    with pytest.raises(ValueError, match="change_prob must lie in"):
        build("InconsistentLabeler", cartpole, change_prob=-0.1)


def test_the_docs_zoo_spec_of_the_wrappers_builds():
    page = (pathlib.Path(__file__).resolve().parent.parent / "docs" / "labelers.md").read_text()
    section = page.split("## Labelers that err as people do")[1]
    (entry,) = yaml.safe_load(section.split("```yaml")[1].split("```")[0]).values()
    labeler = build_from_spec(entry["labeler"])
    assert labeler.name == (
        "BiasedLabeler(preferred_action=1, min_gap=0.1, unsure_prob=0.0, seed=0, "
        "LateLabeler(delay=(1, 3), seed=0, OracleLabeler(HighwayExpert)))"
    )
