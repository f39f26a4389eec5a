"""ICoProSAC and PVPTD3 (continuous actions): Box labels, the phases, the targets by hand, save/load, learning."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import ScriptedLabeler
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.noise import NormalActionNoise

from sb3_icopro import PVPTD3, ICoProSAC
from sb3_icopro.common.corrective import PropagationBatch
from sb3_icopro.common.labeled_buffer import LabeledBuffer
from sb3_icopro.common.replay import transitions_at
from sb3_icopro.labelers import Correction
from sb3_icopro.labels.types import InvalidCorrectionError, Query, validate_corrections


class GoToTarget(gym.Env):
    """A point on [-1, 1] moves by a quarter of the action (in [-2, 2]) each step; the best action is
    ``clip(4 * (0.5 - x), -2, 2)``, which takes it to 0.5. No reward at all: only labels can teach it."""

    observation_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = spaces.Box(-2.0, 2.0, (1,), np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = float(self.np_random.uniform(-1, 1)), 0
        return np.array([self.x], np.float32), {}

    def step(self, action):
        self.x = float(np.clip(self.x + 0.25 * float(action[0]), -1, 1))
        self.t += 1
        return np.array([self.x], np.float32), 0.0, False, self.t >= 20, {}


def best_action(x: np.ndarray) -> np.ndarray:
    return np.clip(4 * (0.5 - x), -2.0, 2.0).astype(np.float32)


class BestActionLabeler(ScriptedLabeler):
    """Says which action it would take: the best one."""

    def preferred_actions(self, query: Query) -> np.ndarray:
        return best_action(query.observations[:, :1])


def worst_step_labeler(tolerance: float = 0.2) -> ScriptedLabeler:
    """Corrects the step whose action is farthest from the best one, to the best one; "all good" when none is off
    by more than ``tolerance``."""

    def answer(query: Query) -> Correction:
        best = best_action(query.observations[:, 0])
        error = np.abs(query.actions[:, 0] - best)
        step = int(error.argmax())
        return Correction({step: best[step : step + 1]}) if error[step] > tolerance else Correction({})

    return BestActionLabeler(answer)


SMALL = dict(
    steps_per_iteration=200,
    buffer_size=2000,
    segment_length=10,
    queries_per_iteration=4,
    propagation_recent_iterations=2,
    batch_size=32,
    labeled_buffer_size=1000,
)


def small_sac(env=None, labeler=None, **kwargs):
    params = {**SMALL, "finetune_max_epochs": 20, **kwargs}
    return ICoProSAC("MlpPolicy", env or GoToTarget(), labeler=labeler or worst_step_labeler(), seed=0, **params)


def small_td3(env=None, labeler=None, **kwargs):
    params = {**SMALL, **kwargs}
    return PVPTD3("MlpPolicy", env or GoToTarget(), labeler=labeler or worst_step_labeler(), seed=0, **params)


GRID = np.linspace(-1, 1, 9, dtype=np.float32)[:, None]


# ------------------------------------------------------------------------------------------- Box labels
def _query(actions: np.ndarray) -> Query:
    n = len(actions)
    return Query(np.zeros((n, 1), np.float32), actions, np.zeros(n), [{}] * n, 1, 0, np.arange(n))


BOX = spaces.Box(np.array([-2.0, 0.0], np.float32), np.array([2.0, 1.0], np.float32))


@pytest.mark.parametrize(
    ("action", "message"),
    [
        (np.array([0.5]), "action of shape"),
        (np.array([0.0, np.nan]), "not a finite number"),
        (np.array([2.5, 0.5]), "element 0 = 2.5 is outside the action space's bounds"),
        (np.array([0.0, -0.1]), "element 1 = -0.1 is outside"),
        ("left", "not an array of numbers"),
    ],
)
def test_box_corrections_are_checked(action, message):
    query = _query(np.zeros((3, 2), np.float32))
    with pytest.raises(InvalidCorrectionError, match=message):
        validate_corrections([query], [Correction({1: action})], action_space=BOX)


def test_valid_box_corrections_and_the_discrete_check_still_hold():
    query = _query(np.zeros((3, 2), np.float32))
    validate_corrections([query], [Correction({0: np.array([2.0, 0.0]), 2: [-1.5, 1.0]})], action_space=BOX)
    discrete = _query(np.zeros(3, np.int64))
    validate_corrections([discrete], [Correction({0: 1})], action_space=spaces.Discrete(2))
    with pytest.raises(InvalidCorrectionError, match=r"outside the action space \(0..1\)"):
        validate_corrections([discrete], [Correction({0: 2})], action_space=spaces.Discrete(2))
    with pytest.raises(TypeError, match="takes the action space"):
        validate_corrections([discrete], [Correction({})])


def test_labeled_buffer_holds_box_actions_and_round_trips(tmp_path):
    buffer = LabeledBuffer(10, spaces.Box(-1, 1, (3,)), BOX, device="cpu")
    buffer.attach_env_buffer(20, 1)
    labels = np.array([[1.5, 0.25], [-2.0, 1.0]], np.float32)
    buffer.add(np.ones((2, 3)), labels, agent_actions=np.zeros((2, 2)), env_positions=np.array([4, 7]), env_index=0)
    buffer.add(np.zeros((1, 3)), np.array([[0.0, 0.5]]))  # agent action unknown: NaN
    assert np.array_equal(buffer.actions[:3], np.array([[1.5, 0.25], [-2.0, 1.0], [0.0, 0.5]], np.float32))
    assert np.isnan(buffer.agent_actions[2]).all()
    _, actions = buffer.get(np.array([1, 0]))
    assert actions.dtype == th.float32 and th.equal(actions, th.as_tensor(labels[::-1].copy()))
    at = buffer.label_actions_at(np.array([7, 5]), np.array([0, 0]))
    assert np.array_equal(at[0], labels[1]) and np.isnan(at[1]).all()
    buffer.save(tmp_path / "labels.npz")
    loaded = LabeledBuffer(10, spaces.Box(-1, 1, (3,)), BOX, device="cpu")
    loaded.load(tmp_path / "labels.npz")
    for name in ("actions", "agent_actions", "is_correction", "env_position", "observations"):
        assert np.array_equal(getattr(loaded, name), getattr(buffer, name), equal_nan=True)
    discrete = LabeledBuffer(10, spaces.Box(-1, 1, (3,)), spaces.Discrete(2), device="cpu")
    with pytest.raises(ValueError, match="actions of shape"):
        discrete.load(tmp_path / "labels.npz")


@pytest.mark.parametrize(
    ("labels", "message"),
    [
        (np.array([[3.0, 0.5]]), "within the action space's bounds"),
        (np.array([[np.inf, 0.5]]), "finite"),
        (np.array([0.5, 0.5]), r"shape \(N, 2\)"),
    ],
)
def test_labeled_buffer_rejects_bad_box_labels(labels, message):
    buffer = LabeledBuffer(10, spaces.Box(-1, 1, (3,)), BOX, device="cpu")
    with pytest.raises(ValueError, match=message):
        buffer.add(np.ones((len(labels), 3)), labels)
    assert len(buffer) == 0


# ------------------------------------------------------------------------------------------- ICoProSAC
def test_icopro_sac_runs_every_phase_and_logs_it(recording_logger):
    logger, writer = recording_logger
    labeler = worst_step_labeler()
    model = small_sac(labeler=labeler)
    model.set_logger(logger)
    model.learn(400)
    assert model.iteration == 2 and len(labeler.seen) == 8
    query = labeler.seen[0]
    assert query.actions.shape == (10, 1) and query.actions.dtype == np.float32 and query.n_actions is None
    assert np.all(np.abs(query.actions) <= 2.0) and np.abs(query.actions).max() > 1.0  # the env's units, not [-1, 1]
    labels = model.labeled_buffer
    assert len(labels) > 0 and labels.actions.shape[1:] == (1,)
    # Each correction is stored as the labeler gave it, beside the agent's rejected action.
    first = labels.is_correction[: len(labels)] == 1
    observed = labels.observations[: len(labels)][first, 0]
    assert np.allclose(labels.actions[: len(labels)][first, 0], best_action(observed))
    for key in [
        "train/finetune_accuracy",
        "train/finetune_epochs",
        "train/critic_loss",
        "train/actor_loss",
        "train/label_margin_loss",
        "train/label_action_loss",
        "train/pseudo_label_margin_loss",
        "train/pseudo_label_action_loss",
        "train/ent_coef",
        "diagnostics/finetune_agreement_corrections",
        "diagnostics/propagation_agreement",
        "diagnostics/propagation_margin_corrections",
        "diagnostics/greedy_mean_0",
        "labels/corrections",
    ]:
        assert key in writer.keys, key
    # The agent's actions are far from the best ones at first: the labeler disagrees on most states.
    assert writer.values("diagnostics/labeler_disagreement")[0] > 0.5


def test_labels_only_and_ablations_change_what_is_computed(recording_logger):
    logger, writer = recording_logger
    model = small_sac(use_td=False, use_pseudo_labels=False, use_finetune=False)
    model.set_logger(logger)
    model.learn(400)
    assert "train/label_action_loss" in writer.keys
    for absent in ("train/critic_loss", "train/actor_loss", "train/ent_coef", "train/pseudo_label_action_loss"):
        assert absent not in writer.keys, absent
    assert "train/finetune_accuracy" not in writer.keys
    with pytest.raises(ValueError, match="no loss term"):
        small_sac(use_td=False, label_weight=0.0, use_pseudo_labels=False)


def test_finetune_phase_fits_the_labels(recording_logger):
    logger, writer = recording_logger
    model = small_sac(
        queries_per_iteration=0, finetune_schedule="reference", finetune_max_epochs=2000, finetune_learning_rate=1e-3
    )
    model.set_logger(logger)
    xs = np.linspace(-1, 1, 20, dtype=np.float32)[:, None]
    model.labeled_buffer.add(xs, best_action(xs), agent_actions=np.zeros_like(xs))
    model.finetune_phase()
    logger.dump()
    assert writer.values("train/finetune_accuracy")[-1] >= 0.98
    assert writer.values("train/finetune_epochs")[-1] < 2000
    predicted = model.predict(xs, deterministic=True)[0]
    assert np.abs(predicted - best_action(xs)).max() <= 0.05 * 4 + 1e-4  # label_tolerance of the range [-2, 2]
    with th.no_grad():
        obs = th.as_tensor(xs)
        q_label = model.min_q(obs, model.scaled_actions(best_action(xs)))
        q_agent = model.min_q(obs, model.scaled_actions(np.zeros_like(xs)))
    far = np.abs(best_action(xs)[:, 0]) > 1.0  # where the margin asked for is at least a quarter of 0.5
    assert (q_label - q_agent)[far].min() > 0


def test_pseudo_labels_are_the_copied_actor_or_the_stored_label():
    model = small_sac()
    model.learn(200)
    model.sync_pseudo_label_actor()
    labels = model.labeled_buffer
    linked = labels.env_position[: len(labels)] >= 0
    positions = np.concatenate([labels.env_position[: len(labels)][linked], [150, 151]])
    envs = np.zeros(len(positions), dtype=np.int64)
    batch = PropagationBatch(transitions_at(model.replay_buffer, positions, envs), positions, envs)
    pseudo = model.pseudo_labels(batch)
    n_linked = int(linked.sum())
    assert th.allclose(pseudo[:n_linked], model.scaled_actions(labels.actions[: len(labels)][linked]))
    with th.no_grad():
        actor = model.actor(batch.samples.observations[n_linked:], deterministic=True)
    assert not set(positions[n_linked:]) & set(positions[:n_linked])
    assert th.allclose(pseudo[n_linked:], actor)


def test_icopro_sac_save_load_keeps_every_label_and_training_continues(tmp_path):
    model = small_sac()
    model.learn(400)
    n = len(model.labeled_buffer)
    assert n > 0
    model.save(tmp_path / "model.zip")
    labeler = worst_step_labeler()
    loaded = ICoProSAC.load(tmp_path / "model.zip", env=GoToTarget(), labeler=labeler)
    for name in ("actions", "agent_actions", "is_correction", "iteration", "segment", "step", "observations"):
        assert np.array_equal(getattr(loaded.labeled_buffer, name)[:n], getattr(model.labeled_buffer, name)[:n]), name
    assert len(loaded.labeled_buffer) == n
    assert np.allclose(loaded.predict(GRID, deterministic=True)[0], model.predict(GRID, deterministic=True)[0])
    assert loaded.iteration == 2 and loaded.margin == model.margin and loaded.label_tolerance == model.label_tolerance
    loaded.learn(200, reset_num_timesteps=False)
    assert loaded.iteration == 3 and len(labeler.seen) == 4 and len(loaded.labeled_buffer) >= n


def test_icopro_sac_records_its_labels_in_a_store_and_another_model_loads_them(tmp_path):
    """Every answer reaches the store (schema v3: action vectors) before the buffer uses it; ``load_labels`` gives a
    new ICoProSAC the same float (N, 1) labels."""
    from sb3_icopro.labelers.store import LabelStore, load_labels

    path = tmp_path / "labels.sqlite"
    seen_at_record = []
    with LabelStore(path, run_id="sac") as store:
        record = store.record

        def record_and_count(queries, corrections, labeler_name):
            seen_at_record.append((len(model.labeled_buffer), len(store)))
            record(queries, corrections, labeler_name)

        store.record = record_and_count  # type: ignore[method-assign]
        model = small_sac(label_store=store)
        model.learn(400)
        n = len(model.labeled_buffer)
        assert n > 0 and len(store) == n
    # Recorded before use: at each record, the buffer held only the labels already stored (none at the first).
    assert len(seen_at_record) == 2 and seen_at_record[0] == (0, 0)
    assert all(buffer == labels for buffer, labels in seen_at_record) and 0 < seen_at_record[1][0] < n

    other = small_sac(labeler=worst_step_labeler())
    with LabelStore(path) as store:
        assert load_labels(store, other, run_id="sac") == n
    ours, theirs = model.labeled_buffer, other.labeled_buffer
    assert theirs.actions[:n].dtype == ours.actions[:n].dtype and theirs.actions[:n].shape == (n, 1)
    assert np.issubdtype(theirs.actions.dtype, np.floating)
    for name in ("observations", "actions", "agent_actions", "is_correction", "iteration", "segment", "step"):
        assert np.array_equal(getattr(theirs, name)[:n], getattr(ours, name)[:n]), name
    assert theirs.n_corrections == ours.n_corrections > 0
    other.learn(200)  # the loaded labels train (their links to the replay buffer are gone)
    assert other.iteration == 1


def test_icopro_sac_with_two_envs():
    env = make_vec_env(GoToTarget, n_envs=2, seed=0)
    model = small_sac(env=env)
    model.learn(400)
    assert model.iteration == 2 and len(model.labeled_buffer) > 0  # 200 steps per iteration, all envs together
    assert set(model.labeled_buffer.env_index[: len(model.labeled_buffer)]) <= {0, 1}


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"train_freq": 4}, "steps_per_iteration instead of train_freq"),
        ({"label_tolerance": 2.0}, "label_tolerance"),
        ({"label_loss_space": "tanh"}, "label_loss_space"),
        ({"actor_q_normalization": 0.0}, "actor_q_normalization"),
        ({"label_dimension_weights": [1.0, 2.0]}, "label_dimension_weights must hold 1 finite"),  # 1-D actions
        ({"label_dimension_weights": [-1.0]}, "label_dimension_weights"),
        ({"label_dimension_weights": [0.0]}, "not all 0"),
    ],
)
def test_icopro_sac_rejects_what_it_cannot_do(kwargs, message):
    with pytest.raises(ValueError, match=message):
        small_sac(**kwargs)


@pytest.mark.parametrize("label_loss_space", ["squashed", "unsquashed"])
def test_label_dimension_weights_scale_the_actor_label_terms(label_loss_space):
    model = small_sac(label_loss_space=label_loss_space)
    observations, labels = th.linspace(-1, 1, 8).reshape(8, 1), th.full((8, 1), 0.5)
    plain, plain_actions = model.actor_label_terms(observations, labels)
    model.label_dimension_weights = (3.0,)
    weighted, weighted_actions = model.actor_label_terms(observations, labels)
    assert plain > 0 and th.isclose(weighted, 3 * plain) and th.equal(weighted_actions, plain_actions)


@pytest.mark.parametrize("label_loss_space", ["squashed", "unsquashed"])
def test_the_actor_loss_options_train_and_log(recording_logger, label_loss_space):
    logger, writer = recording_logger
    model = small_sac(label_loss_space=label_loss_space, actor_q_normalization=2.5, gradient_steps=20)
    model.set_logger(logger)
    model.learn(400)
    # The SAC actor term is rescaled by 2.5 / mean |Q| (logged), in every propagation phase.
    assert len(writer.values("train/actor_q_scale")) == 2 and all(s > 0 for s in writer.values("train/actor_q_scale"))
    assert writer.values("train/label_action_loss")[-1] >= 0


def test_an_invalid_box_correction_stores_nothing():
    stored = []

    class Store:
        def record(self, queries, corrections, labeler_name):
            stored.append(corrections)

    labeler = ScriptedLabeler(lambda query: Correction({0: np.array([3.0], np.float32)}))  # outside [-2, 2]
    model = small_sac(labeler=labeler, label_store=Store())
    with pytest.raises(InvalidCorrectionError, match="outside the action space's bounds"):
        model.learn(200)
    assert len(model.labeled_buffer) == 0 and stored == []


def test_continuous_algorithms_need_a_box_action_space():
    with pytest.raises(AssertionError, match="only supports"):  # SB3's own check
        ICoProSAC("MlpPolicy", gym.make("CartPole-v1"), finetune_max_epochs=1, **SMALL)


# ---------------------------------------------------------------------------------------------- PVPTD3
def test_pvp_td3_runs_and_ignores_the_reward(recording_logger):
    logger, writer = recording_logger
    model = small_td3(action_noise=NormalActionNoise(np.zeros(1), 0.3 * np.ones(1)))
    model.set_logger(logger)
    model.learn(400)
    assert len(model.labeled_buffer) > 0
    assert {"train/td_loss", "train/proxy_value_loss", "train/actor_loss", "diagnostics/propagation_agreement"} <= writer.keys


def test_pvp_td3_targets_on_a_constructed_batch():
    model = small_td3(target_policy_noise=0.0)
    model.learn(200)
    positions = np.arange(20, 40)
    envs = np.zeros(20, dtype=np.int64)
    samples = transitions_at(model.replay_buffer, positions, envs)
    samples = samples._replace(rewards=th.full_like(samples.rewards, 5.0))  # must not count
    batch = PropagationBatch(samples, positions, envs)
    with th.no_grad():
        next_q = th.cat(model.critic_target(samples.next_observations, model.actor_target(samples.next_observations)), 1)
        target = (1 - samples.dones) * model.gamma * next_q.min(dim=1, keepdim=True).values
        q1, q2 = model.critic(samples.observations, samples.actions)
        expected = ((q1 - target) ** 2).mean() + ((q2 - target) ** 2).mean()
        assert th.isclose(model.zero_reward_td_loss(batch), expected)
        labels = model.label_batch(np.arange(len(model.labeled_buffer)))
        q_label = model.critic(labels.observations, labels.label_actions)
        q_agent = model.critic(labels.observations, labels.agent_actions)
        by_hand = [
            ((ql.reshape(-1) - 1) ** 2 + labels.rejected * (qa.reshape(-1) + 1) ** 2).mean()
            for ql, qa in zip(q_label, q_agent, strict=True)
        ]
        assert th.isclose(model.proxy_value_terms(labels), (by_hand[0] + by_hand[1]) / 2)
    assert labels.rejected.sum() == model.labeled_buffer.n_corrections


def test_pvp_td3_save_load_keeps_every_label(tmp_path):
    model = small_td3()
    model.learn(200)
    model.save(tmp_path / "pvp.zip")
    loaded = PVPTD3.load(tmp_path / "pvp.zip")  # without an env, as to look at the labels
    n = len(model.labeled_buffer)
    assert len(loaded.labeled_buffer) == n > 0
    assert np.array_equal(loaded.labeled_buffer.actions[:n], model.labeled_buffer.actions[:n])
    assert np.allclose(loaded.predict(GRID, deterministic=True)[0], model.predict(GRID, deterministic=True)[0])


# -------------------------------------------------------------------------------------------- learning
@pytest.mark.slow
def test_icopro_sac_learns_from_corrections_alone():
    """With no reward at all, 50 corrections over 10 iterations teach the policy to head for the target."""
    model = ICoProSAC(
        "MlpPolicy",
        GoToTarget(),
        labeler=worst_step_labeler(),
        steps_per_iteration=200,
        buffer_size=4000,
        segment_length=10,
        queries_per_iteration=5,
        propagation_recent_iterations=3,
        batch_size=64,
        finetune_max_epochs=100,
        seed=0,
    )
    before = np.abs(model.predict(GRID, deterministic=True)[0] - best_action(GRID)).mean()
    model.learn(2000)
    after = np.abs(model.predict(GRID, deterministic=True)[0] - best_action(GRID)).mean()
    assert after < 0.3 < before


@pytest.mark.slow
def test_pvp_td3_learns_from_corrections_alone():
    """The PVP baseline learns the same task from its proxy values, given exploration noise."""
    model = PVPTD3(
        "MlpPolicy",
        GoToTarget(),
        labeler=worst_step_labeler(),
        steps_per_iteration=200,
        buffer_size=8000,
        segment_length=10,
        queries_per_iteration=5,
        propagation_recent_iterations=3,
        batch_size=64,
        action_noise=NormalActionNoise(np.zeros(1), 0.3 * np.ones(1)),
        seed=0,
    )
    before = np.abs(model.predict(GRID, deterministic=True)[0] - best_action(GRID)).mean()
    model.learn(4000)
    after = np.abs(model.predict(GRID, deterministic=True)[0] - best_action(GRID)).mean()
    assert after < 0.6 < before


@pytest.mark.parametrize(
    ("make", "selection"),
    [
        (small_sac, "uncertainty"),
        (small_sac, "td_error"),
        (small_sac, "novelty+uniform"),
        (small_td3, "novelty"),  # TD3's actor features (its mu's hidden layers)
    ],
)
def test_named_query_selectors_run_with_continuous_actions(make, selection):
    labeler = worst_step_labeler()
    model = make(labeler=labeler, query_selection=selection)
    model.learn(400)
    assert model.iteration == 2 and len(labeler.seen) == 8
    by_score = [query for query in labeler.seen if query.selection_name == selection.split("+")[0]]
    assert len(by_score) >= 6 and all(np.isfinite(query.selection_score) for query in by_score)
    assert {query.selection_name for query in labeler.seen} <= {selection.split("+")[0], "uniform"}
