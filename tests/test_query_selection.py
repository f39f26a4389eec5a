"""Query selection: each selector finds the segment it is meant to, the mixture keeps its uniform share, and the
default stays the reference's uniform draw, bit for bit."""

from __future__ import annotations

import pathlib
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import SMALL_ICOPRO, ScriptedLabeler, cartpole_zero_proxy, first_state_correction
from gymnasium import spaces
from stable_baselines3.common.envs import FakeImageEnv

from sb3_icopro import PVP, ICoPro
from sb3_icopro.common.query_selection import (
    DisagreementSelector,
    MixtureSelector,
    NoveltySelector,
    QuerySelector,
    SegmentSelection,
    TDErrorSelector,
    UncertaintySelector,
    UniformSelector,
    make_selector,
    q_features,
    select_segments,
)
from sb3_icopro.common.segments import Segment, cut_segments
from sb3_icopro.labelers import Correction

DATA = pathlib.Path(__file__).parent / "data"


class EndlessEnv(gym.Env):
    """Two-number observations, two actions, never ends: its replay data is written by hand in these tests."""

    observation_space = spaces.Box(-100.0, 100.0, (2,), np.float32)
    action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {}

    def step(self, action):
        return np.zeros(2, np.float32), 0.0, False, False, {}


def linear_model(**kwargs) -> ICoPro:
    """An ICoPro whose Q-networks are one linear layer (Q = W s + b, no hidden layer): Q-values set by hand."""
    params = dict(steps_per_iteration=40, segment_length=10, queries_per_iteration=1, buffer_size=100, n_steps=1)
    return ICoPro("MlpPolicy", EndlessEnv(), policy_kwargs=dict(net_arch=[]), seed=0, **{**params, **kwargs})


def set_q(network, weight, bias=(0.0, 0.0)) -> None:
    layer = network.q_net[0]
    with th.no_grad():
        layer.weight.copy_(th.as_tensor(weight, dtype=th.float32))
        layer.bias.copy_(th.as_tensor(bias, dtype=th.float32))


def fill_iteration(model: ICoPro, xs: np.ndarray, rewards: np.ndarray | None = None) -> None:
    """One iteration of replay data: the states (x, 1), action 0, the given rewards, no episode end."""
    rewards = np.zeros(len(xs)) if rewards is None else rewards
    for step, x in enumerate(xs):
        obs = np.array([[x, 1.0]], np.float32)
        next_x = xs[step + 1] if step + 1 < len(xs) else x
        model.replay_buffer.add(
            obs, np.array([[next_x, 1.0]], np.float32), np.array([[0]]), np.array([rewards[step]]), np.array([False]), [{}]
        )


def segment_xs(*values: float) -> np.ndarray:
    """Ten steps per segment, each segment's states spread around its value."""
    return np.concatenate([value + np.linspace(0.0, 0.01, 10) for value in values])


def chosen_with(selection, model: ICoPro, n_queries: int = 1) -> list[int]:
    model.query_selection = selection
    model.query_selector = make_selector(selection)
    model.queries_per_iteration = n_queries
    return [index for index, _ in model.select_segments().pairs]


# ---------------------------------------------------------------------------------- each selector, known answer
def test_uncertainty_picks_the_segment_whose_greedy_action_barely_wins():
    model = linear_model()
    set_q(model.q_net, [[1.0, 0.0], [0.0, 0.0]])  # Q(s, 0) = x, Q(s, 1) = 0: the gap is |x|
    fill_iteration(model, segment_xs(3.0, -2.0, 0.02, 5.0))
    assert chosen_with("uncertainty", model) == [2]
    scores = UncertaintySelector().score(model, model.candidate_segments())
    np.testing.assert_allclose(scores, [-3.005, -1.995, -0.025, -5.005], atol=1e-5)
    assert chosen_with("uncertainty", model, n_queries=2) == [1, 2]


def test_disagreement_picks_the_segment_where_online_and_target_greedy_actions_differ():
    model = linear_model()
    set_q(model.q_net, [[1.0, 0.0], [0.0, 0.0]])  # action 0 where x > 0
    set_q(model.q_net_target, [[1.0, 0.0], [0.0, 0.0]], bias=(-0.5, 0.0))  # action 0 where x > 0.5
    fill_iteration(model, segment_xs(2.0, -1.0, 0.2, 4.0))
    np.testing.assert_array_equal(DisagreementSelector().score(model, model.candidate_segments()), [0, 0, 1, 0])
    assert chosen_with("disagreement", model) == [2]


def test_td_error_picks_the_segment_with_the_surprising_proxy_reward():
    model = linear_model()
    set_q(model.q_net, np.zeros((2, 2)))
    set_q(model.q_net_target, np.zeros((2, 2)))
    rewards = np.zeros(40)
    rewards[10:20] = 5.0
    fill_iteration(model, segment_xs(1.0, 2.0, 3.0, 4.0), rewards)
    np.testing.assert_allclose(TDErrorSelector().score(model, model.candidate_segments()), [0, 5, 0, 0])
    assert chosen_with("td_error", model) == [1]
    # With Q = gamma-discounted values that explain the rewards elsewhere, the reward still stands out.
    set_q(model.q_net, [[0.0, 0.0], [0.0, 0.0]], bias=(1.0, 1.0))
    set_q(model.q_net_target, [[0.0, 0.0], [0.0, 0.0]], bias=(1.0, 1.0))
    scores = TDErrorSelector().score(model, model.candidate_segments())
    np.testing.assert_allclose(scores, [0.01, 4.99, 0.01, 0.01], atol=1e-5)


def test_novelty_picks_the_segment_farthest_from_the_labeled_states():
    model = linear_model()
    fill_iteration(model, segment_xs(1.0, 40.0, 2.0, 3.0))
    segments = model.candidate_segments()
    # No label yet: every segment scores 0, so the choice is the random tie-break.
    np.testing.assert_array_equal(NoveltySelector().score(model, segments), np.zeros(4))
    labeled = np.array([[x, 1.0] for x in segment_xs(1.0, 2.0, 3.0)], np.float32)
    model.labeled_buffer.add(labeled, np.zeros(len(labeled), np.int64))
    scores = NoveltySelector().score(model, segments)
    assert np.argmax(scores) == 1 and scores[1] > 35 and np.all(scores[[0, 2, 3]] < 1e-5)
    assert chosen_with("novelty", model) == [1]
    # Fewer reference states than labels: evenly spaced ones, still the same answer.
    np.testing.assert_allclose(NoveltySelector(max_reference=3).score(model, segments)[1], scores[1], atol=1.0)


def test_novelty_measures_distance_in_the_networks_features():
    model = ICoPro("DuelingMlpPolicy", cartpole_zero_proxy(), seed=0, **SMALL_ICOPRO)
    observations = th.zeros((5, 4))
    assert q_features(model.q_net, observations).shape == (5, 128)  # the dueling trunk's output
    mlp = ICoPro("MlpPolicy", cartpole_zero_proxy(), seed=0, **SMALL_ICOPRO)
    features = q_features(mlp.q_net, observations)
    assert features.shape == (5, 64)  # the last hidden layer, what the output layer reads
    th.testing.assert_close(mlp.q_net.q_net[-1](features), mlp.q_net(observations))


def test_max_reduction_scores_a_segment_by_its_most_uncertain_state():
    model = linear_model()
    set_q(model.q_net, [[1.0, 0.0], [0.0, 0.0]])
    xs = segment_xs(1.0, 0.6, 3.0, 4.0)
    xs[5] = 0.001  # one uncertain state in segment 0
    fill_iteration(model, xs)
    assert chosen_with(UncertaintySelector(), model) == [1]
    assert chosen_with(UncertaintySelector(reduce="max"), model) == [0]


# ------------------------------------------------------------------------------------------ choosing and mixing
class FixedScores(QuerySelector):
    def __init__(self, scores):
        self.scores = np.asarray(scores, dtype=float)

    def score(self, model, segments):
        return self.scores


def candidates(n: int) -> list[Segment]:
    return [Segment(0, np.arange(10) + 10 * index) for index in range(n)]


def test_top_scores_are_chosen_and_ties_are_broken_by_the_seeded_rng():
    np.random.seed(0)
    selection = select_segments(FixedScores([0.1, 0.9, 0.5, 0.9, -np.inf]), None, candidates(5), 3)
    assert list(selection.indices) == [1, 2, 3] and selection.names == ["FixedScores"] * 3
    assert selection.scores == [0.9, 0.5, 0.9]
    draws = set()
    for seed in range(20):
        np.random.seed(seed)
        first = list(select_segments(FixedScores(np.ones(8)), None, candidates(8), 2).indices)
        np.random.seed(seed)
        assert list(select_segments(FixedScores(np.ones(8)), None, candidates(8), 2).indices) == first
        draws.add(tuple(first))
    assert len(draws) > 5


def test_mixture_draws_its_uniform_share_from_the_segments_not_chosen_by_score():
    scores = np.arange(20.0)
    mixture = MixtureSelector(FixedScores(scores), uniform_share=0.25)
    assert mixture.name == "FixedScores+uniform"
    assert [mixture.n_uniform(n) for n in (0, 1, 4, 8, 10, 30)] == [0, 1, 1, 2, 3, 8]
    drawn: set[int] = set()
    for seed in range(60):
        np.random.seed(seed)
        selection = select_segments(mixture, None, candidates(20), 8)
        by_score = [i for i, name in zip(selection.indices, selection.names, strict=True) if name == "FixedScores"]
        uniform = [i for i, name in zip(selection.indices, selection.names, strict=True) if name == "uniform"]
        assert by_score == list(range(14, 20)) and len(uniform) == 2 and max(uniform) < 14
        assert all(score is None for score, name in zip(selection.scores, selection.names, strict=True) if name == "uniform")
        drawn.update(int(i) for i in uniform)
        np.testing.assert_array_equal(selection.candidate_scores, scores)
    assert drawn == set(range(14))  # no segment is starved
    np.random.seed(0)
    assert select_segments(MixtureSelector(FixedScores(scores), 1.0), None, candidates(20), 5).names == ["uniform"] * 5


def test_selection_is_logged_and_carried_on_the_queries(recording_logger):
    logger, writer = recording_logger
    labeler = ScriptedLabeler(lambda query: Correction({0: 1 - int(query.actions[0])}))
    model = ICoPro(
        "MlpPolicy", cartpole_zero_proxy(), labeler=labeler, seed=0, query_selection="uncertainty+uniform", **SMALL_ICOPRO
    )
    model.set_logger(logger)
    model.learn(400, log_interval=1)
    assert {"queries/candidates", "queries/chosen_by_score", "queries/score_chosen_mean"} <= writer.keys
    assert writer.values("queries/chosen_by_score") == [3, 3] and writer.values("queries/chosen_uniformly") == [1, 1]
    names = [query.selection_name for query in labeler.seen]
    assert sorted(set(names)) == ["uncertainty", "uniform"] and len(names) == 8
    for query in labeler.seen:
        assert (query.selection_score is None) == (query.selection_name == "uniform")
        assert query.selection_score is None or query.selection_score <= 0.0  # minus a Q-gap
    labeler = ScriptedLabeler(first_state_correction(0))
    uniform = make_model_with("uniform", labeler)
    uniform.set_logger(logger)
    uniform.learn(200)
    assert {(q.selection_name, q.selection_score) for q in labeler.seen} == {("uniform", None)}
    assert writer.records[-1]["queries/chosen_uniformly"] == 4 and writer.records[-1]["queries/candidates"] >= 4
    assert "queries/score_chosen_mean" not in writer.records[-1]


def make_model_with(selection, labeler, cls=ICoPro, env=None, **kwargs):
    params = {**SMALL_ICOPRO, **kwargs}
    if not issubclass(cls, ICoPro):
        params.pop("finetune_max_epochs")
    return cls("MlpPolicy", env or cartpole_zero_proxy(), labeler=labeler, seed=0, query_selection=selection, **params)


@pytest.mark.parametrize("selection", ["uncertainty", "disagreement", "td_error", "novelty", "novelty+uniform"])
def test_every_selector_runs_in_icopro_and_its_baselines(selection):
    for cls in (ICoPro, PVP):
        labeler = ScriptedLabeler(first_state_correction(1))
        model = make_model_with(selection, labeler, cls)
        model.learn(400)
        assert model.iteration == 2 and len(labeler.seen) == 8
        assert {q.selection_name for q in labeler.seen} <= {selection.split("+")[0], "uniform"}


def test_selectors_read_image_observations_through_the_replay_helpers():
    env = FakeImageEnv(screen_height=40, screen_width=40, n_channels=1, discrete=True)
    for selection in ("td_error", "novelty", "uncertainty"):
        labeler = ScriptedLabeler(first_state_correction(2))
        params = {**SMALL_ICOPRO, "steps_per_iteration": 60, "finetune_max_epochs": 5, "buffer_size": 500}
        model = ICoPro("CnnPolicy", env, labeler=labeler, query_selection=selection, **params)
        model.learn(120)
        assert {q.selection_name for q in labeler.seen} == {selection}
        assert all(np.isfinite(q.selection_score) for q in labeler.seen)


# ---------------------------------------------------------------------------------------- errors, save and load
@pytest.mark.parametrize(
    ("selection", "message"),
    [
        ("bogus", "Unknown query_selection 'bogus'"),
        ("uniform+uniform", "Unknown query_selection"),
        ("uncertainty+novelty", "Unknown query_selection"),
        (3, "query_selection must be a selector's name or a QuerySelector, got 3"),
    ],
)
def test_bad_selection_names_are_rejected_at_construction(selection, message):
    with pytest.raises(ValueError, match=message):
        make_model_with(selection, None)


def test_bad_selector_values_are_rejected():
    with pytest.raises(ValueError, match=r"uniform_share must lie in \[0, 1\], got 1.5"):
        MixtureSelector(UncertaintySelector(), uniform_share=1.5)
    with pytest.raises(ValueError, match="needs a QuerySelector"):
        MixtureSelector("uncertainty")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="not a 'uniform'"):
        MixtureSelector(UniformSelector())
    with pytest.raises(ValueError, match="reduce must be one of"):
        UncertaintySelector(reduce="median")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="max_reference must be >= 1"):
        NoveltySelector(max_reference=0)
    with pytest.raises(ValueError, match=r"must score each of the 3 segments .* 1 NaN"):
        select_segments(FixedScores([0.0, np.nan, 1.0]), None, candidates(3), 1)
    with pytest.raises(ValueError, match=r"got shape \(2,\)"):
        select_segments(FixedScores([0.0, 1.0]), None, candidates(3), 1)


@pytest.mark.parametrize("selection", ["novelty+uniform", MixtureSelector(TDErrorSelector(reduce="max"), 0.5)])
def test_save_and_load_keep_the_selector(tmp_path, selection):
    model = make_model_with(selection, ScriptedLabeler(first_state_correction(1)))
    model.learn(200)
    model.save(tmp_path / "model.zip")
    loaded = ICoPro.load(tmp_path / "model.zip", env=cartpole_zero_proxy(), labeler=ScriptedLabeler(first_state_correction(1)))
    assert loaded.query_selection == selection and loaded.query_selector == model.query_selector
    assert loaded.query_selector == make_selector(selection)
    loaded.learn(200, reset_num_timesteps=False)
    assert loaded.iteration == 2


# ------------------------------------------------------------------------------------- uniform: today's behaviour
def test_uniform_selection_repeats_the_recorded_run():
    """The queries and final parameters of a run recorded at 7875b37, before query selection existed.

    The queries must be the same to the letter; the parameters to 1e-6, because torch's CPU kernels differ in the
    last bits between processors (6e-8 at most between the recording machine and others, same torch). A real change
    of behaviour moves the queries or the parameters by far more; the tests below compare old and new code in the
    same process, bit for bit.
    """
    recorded = np.load(DATA / "uniform_selection_cartpole.npz")
    if str(recorded["torch_version"]) != th.__version__:
        pytest.skip(f"recorded with torch {recorded['torch_version']}, this is {th.__version__}")
    sys.path.insert(0, str(DATA))
    from record_selection_fixtures import uniform_run

    keys, parameters = uniform_run()
    np.testing.assert_array_equal(keys, recorded["keys"])
    np.testing.assert_allclose(parameters, recorded["parameters"], rtol=0, atol=1e-6)


class LegacyDraw:
    """sb3-icopro's segment draw before query selection (``_draw_segments`` at 7875b37), as a selection."""

    def select_segments(self):
        positions = self._newest_positions()
        segments = cut_segments(
            positions, self.replay_buffer.dones[positions], self.segment_length, align=self.segment_alignment, cut="whole"
        )
        n_queries = min(self.queries_per_iteration, len(segments))
        chosen = np.sort(np.random.choice(len(segments), size=n_queries, replace=False))
        return SegmentSelection(
            chosen, [segments[i] for i in chosen], ["uniform"] * n_queries, [None] * n_queries, len(segments)
        )


class LegacyPVP(LegacyDraw, PVP):
    pass


class LegacyICoPro(LegacyDraw, ICoPro):
    pass


@pytest.mark.parametrize(("cls", "legacy"), [(PVP, LegacyPVP), (ICoPro, LegacyICoPro)])
def test_uniform_selection_draws_what_the_old_code_drew(cls, legacy):
    runs = []
    for model_cls in (cls, legacy):
        labeler = ScriptedLabeler(lambda query: Correction({0: 1 - int(query.actions[0])}))
        model = make_model_with("uniform", labeler, model_cls, queries_per_iteration=6)
        model.learn(600)
        runs.append(([(q.iteration, q.segment_index, q.env_index) for q in labeler.seen], model.policy.state_dict()))
    (keys, parameters), (legacy_keys, legacy_parameters) = runs
    assert keys == legacy_keys and len(keys) > 6
    for name, tensor in parameters.items():
        assert th.equal(tensor, legacy_parameters[name]), name


def test_selectors_score_dict_observations():
    from stable_baselines3.common.envs import SimpleMultiObsEnv

    params = {**SMALL_ICOPRO, "n_steps": 1, "steps_per_iteration": 50, "queries_per_iteration": 0}
    model = ICoPro("MultiInputPolicy", SimpleMultiObsEnv(random_start=True), seed=0, **params)
    model.learn(50)
    segments = model.candidate_segments()
    observations = {key: value[[0, 1], 0] for key, value in model.replay_buffer.observations.items()}
    model.labeled_buffer.add(observations, np.zeros(2, np.int64))
    for selector in (UncertaintySelector(), DisagreementSelector(), TDErrorSelector(), NoveltySelector()):
        scores = selector.score(model, segments)
        assert scores.shape == (len(segments),) and np.isfinite(scores).all(), selector.name


# ------------------------------------------------------------------------------- continuous actions (actor-critic)
class EndlessBoxEnv(EndlessEnv):
    """EndlessEnv with one action in [-1, 1]."""

    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)


def box_model(cls=None, **kwargs):
    from sb3_icopro import ICoProSAC

    params = dict(steps_per_iteration=40, segment_length=10, queries_per_iteration=1, buffer_size=100, batch_size=8)
    return (cls or ICoProSAC)("MlpPolicy", EndlessBoxEnv(), seed=0, **{**params, **kwargs})


def fill_box_iteration(model, xs: np.ndarray, rewards: np.ndarray | None = None) -> None:
    """As :func:`fill_iteration`, with the action 0.0 (scaled: the middle of the box) at every step."""
    rewards = np.zeros(len(xs)) if rewards is None else rewards
    for step, x in enumerate(xs):
        next_x = xs[step + 1] if step + 1 < len(xs) else x
        model.replay_buffer.add(
            np.array([[x, 1.0]], np.float32),
            np.array([[next_x, 1.0]], np.float32),
            np.zeros((1, 1), np.float32),
            np.array([rewards[step]]),
            np.array([False]),
            [{}],
        )


def test_continuous_disagreement_scores_the_distance_to_the_reference_actor(monkeypatch):
    model = box_model()
    fill_box_iteration(model, segment_xs(1.0, 2.0, 3.0, 0.5))

    # The reference agrees with the actor except where x > 2.5, where it says +1.
    def reference(observations):
        own = model.deterministic_actions(observations)
        return th.where(observations[:, :1] > 2.5, th.ones_like(own), own)

    monkeypatch.setattr(model, "reference_actions", reference)
    scores = DisagreementSelector().score(model, model.candidate_segments())
    assert scores[2] > 0.05 and np.all(scores[[0, 1, 3]] == 0)
    assert chosen_with("disagreement", model) == [2]


def test_continuous_disagreement_reads_the_pseudo_label_actor_and_the_target_actor():
    from sb3_icopro import PVPTD3

    sac, td3 = box_model(), box_model(PVPTD3)
    for model in (sac, td3):
        fill_box_iteration(model, segment_xs(1.0, 2.0, 3.0, 0.5))
    # Nothing trained yet: ICoProSAC's pseudo-label actor is a fresh actor, TD3's target a copy of its actor.
    assert DisagreementSelector().score(sac, sac.candidate_segments()).max() > 0
    np.testing.assert_array_equal(DisagreementSelector().score(td3, td3.candidate_segments()), np.zeros(4))
    sac.sync_pseudo_label_actor()  # the copy the propagation phase starts from: no disagreement left
    np.testing.assert_array_equal(DisagreementSelector().score(sac, sac.candidate_segments()), np.zeros(4))


def test_continuous_uncertainty_scores_the_spread_of_the_critics(monkeypatch):
    model = box_model()
    fill_box_iteration(model, segment_xs(1.0, -4.0, 2.0, 3.0))
    monkeypatch.setattr(model, "critic", lambda obs, actions: (th.zeros(len(obs), 1), obs[:, :1]))  # spread |x|
    scores = UncertaintySelector().score(model, model.candidate_segments())
    np.testing.assert_allclose(scores, [1.005, 3.995, 2.005, 3.005], atol=1e-5)
    assert chosen_with("uncertainty", model) == [1]


def test_continuous_td_error_picks_the_surprising_proxy_reward(monkeypatch):
    model = box_model()
    rewards = np.zeros(40)
    rewards[20:30] = -3.0
    fill_box_iteration(model, segment_xs(1.0, 2.0, 3.0, 4.0), rewards)
    zeros = lambda obs, actions: (th.zeros(len(obs), 1), th.zeros(len(obs), 1))  # noqa: E731
    monkeypatch.setattr(model, "critic", zeros)
    monkeypatch.setattr(model, "critic_target", zeros)
    np.testing.assert_allclose(TDErrorSelector().score(model, model.candidate_segments()), [0, 0, 3, 0])
    assert chosen_with("td_error", model) == [2]


def test_continuous_novelty_picks_the_segment_farthest_from_the_labels():
    model = box_model()
    fill_box_iteration(model, segment_xs(1.0, 40.0, 2.0, 3.0))
    labeled = np.array([[x, 1.0] for x in segment_xs(1.0, 2.0, 3.0)], np.float32)
    model.labeled_buffer.add(labeled, np.zeros((len(labeled), 1), np.float32))
    scores = NoveltySelector().score(model, model.candidate_segments())
    assert np.argmax(scores) == 1 and np.all(scores[[0, 2, 3]] < 1e-3) and scores[1] > 10  # cdist: float32 error
    assert chosen_with("novelty", model) == [1]


# ------------------------------------------------------------------------------- the protocol: any model family
class ThirdFamily:
    """Not an algorithm: the least a model must give the selectors (:class:`SelectionModel`), from fixed tables.

    The state at replay position p has the value p; the quantities are simple functions of it.
    """

    def __init__(self, n_labels: int = 0) -> None:
        self.labeled_buffer = [0] * n_labels  # only its length is read here

    def replay_observations(self, positions, env_indices):
        return th.as_tensor(positions, dtype=th.float32).reshape(-1, 1)

    def replay_transitions(self, positions, env_indices):
        return self.replay_observations(positions, env_indices)

    def labeled_observations(self, indices):
        return th.zeros(len(indices), 1)

    def value_spread(self, observations):
        return observations.reshape(-1).numpy() % 7

    def reference_disagreement(self, observations):
        return (observations.reshape(-1).numpy() >= 30).astype(np.float64)

    def td_errors(self, samples):
        return (samples.reshape(-1) - 12).abs()

    def state_features(self, observations):
        return observations


def test_selectors_read_only_what_the_protocol_names():
    """A new family of models needs no change to the selectors: each reads only its SelectionModel methods."""
    model = ThirdFamily()
    segments = [Segment(0, np.arange(start, start + 10)) for start in (0, 10, 20, 30)]
    np.testing.assert_allclose(UncertaintySelector(reduce="max").score(model, segments), [6, 6, 6, 6])
    np.testing.assert_array_equal(DisagreementSelector().score(model, segments), [0, 0, 0, 1])
    assert int(np.argmax(TDErrorSelector().score(model, segments))) == 3
    np.testing.assert_array_equal(NoveltySelector().score(model, segments), np.zeros(4))
    np.testing.assert_allclose(NoveltySelector().score(ThirdFamily(n_labels=2), segments), [4.5, 14.5, 24.5, 34.5])
