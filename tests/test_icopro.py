"""ICoPro's contract: phases, ablations, spaces, validation, save/load."""

import io
import json
import zipfile

import numpy as np
import pytest
import torch as th
from conftest import SMALL_ICOPRO, ScriptedLabeler, cartpole_zero_proxy, first_state_correction
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import FakeImageEnv, SimpleMultiObsEnv

from sb3_icopro import ICoPro, LabelerCallback
from sb3_icopro.common.corrective import PropagationBatch
from sb3_icopro.common.losses import td_loss, td_targets
from sb3_icopro.common.replay import transitions_at
from sb3_icopro.labelers import Correction, InvalidCorrectionError

PHASE_KEYS = {
    "train/finetune_loss",
    "train/finetune_accuracy",
    "train/finetune_epochs",
    "train/finetune_updates",
    "train/finetune_new_labels",
    "train/finetune_seconds",
    "train/td_loss",
    "train/td_n_step_loss",
    "train/label_margin_loss",
    "train/pseudo_label_margin_loss",
    "labels/total",
    "labels/this_iteration",
    "labels/all_good_segments",
}


def make_model(env=None, labeler=None, **kwargs):
    params = {**SMALL_ICOPRO, **kwargs}
    labeler = labeler if labeler is not None else ScriptedLabeler(first_state_correction(1))
    return ICoPro("MlpPolicy", env if env is not None else cartpole_zero_proxy(), labeler=labeler, seed=0, **params)


def test_learn_runs_every_phase_and_logs_it(recording_logger):
    logger, writer = recording_logger
    answers = iter([Correction({}), Correction({0: 1})] * 6)
    model = make_model(labeler=ScriptedLabeler(lambda query: next(answers)))
    model.set_logger(logger)
    model.learn(600, log_interval=1)
    assert writer.keys >= PHASE_KEYS
    assert model.iteration == 3
    # 4 queries an iteration: half "all good" (10 labels each), half one correction.
    assert len(model.labeled_buffer) == 3 * (2 * 10 + 2 * 1)
    assert model.labeled_buffer.n_corrections == 6
    assert max(writer.values("labels/all_good_segments")) == 2


@pytest.mark.parametrize(
    ("flags", "absent"),
    [
        (
            {"use_finetune": False},
            {
                "train/finetune_loss",
                "train/finetune_accuracy",
                "train/finetune_epochs",
                "train/finetune_updates",
                "train/finetune_new_labels",
                "train/finetune_seconds",
            },
        ),
        ({"use_pseudo_labels": False}, {"train/pseudo_label_margin_loss"}),
        ({"use_td": False}, {"train/td_loss", "train/td_n_step_loss"}),
        ({"n_steps": 1}, {"train/td_n_step_loss"}),
    ],
)
def test_ablation_flags_change_what_is_computed(recording_logger, flags, absent):
    logger, writer = recording_logger
    model = make_model(**flags)
    model.set_logger(logger)
    model.learn(600, log_interval=1)
    assert not absent & writer.keys
    assert (PHASE_KEYS - absent) <= writer.keys


def test_queries_are_segments_of_the_newest_iteration_within_one_episode():
    labeler = ScriptedLabeler(first_state_correction(0))
    model = make_model(labeler=labeler, queries_per_iteration=50)
    model.learn(400)
    dones = model.replay_buffer.dones
    for query in labeler.seen:
        assert len(query) == 10
        assert not dones[query.buffer_positions[:-1], query.env_index].any()
        np.testing.assert_array_equal(query.actions, model.replay_buffer.actions[query.buffer_positions, 0, 0])
        assert len(query.infos) == 10 and query.frames is None
    iteration_2 = [q for q in labeler.seen if q.iteration == 2]
    assert iteration_2 and all(q.buffer_positions.min() >= 200 for q in iteration_2)


@pytest.mark.parametrize(
    ("answer", "message"),
    [
        (lambda q: Correction({10: 0}), "step 10 is outside the segment"),
        (lambda q: Correction({0: 2}), "action 2 is outside the action space"),
        (lambda q: Correction({-1: 0}), "step -1 is outside"),
        (lambda q: "all good", "not a Correction"),
    ],
)
def test_invalid_corrections_raise_and_store_nothing_of_the_batch(answer, message):
    calls = []

    def first_valid_then_bad(query):
        calls.append(query)
        return Correction({0: 1}) if len(calls) == 1 else answer(query)

    model = make_model(labeler=ScriptedLabeler(first_valid_then_bad))
    with pytest.raises(InvalidCorrectionError, match=message) as error:
        model.learn(200)
    assert "iteration 1, segment" in str(error.value)
    assert len(model.labeled_buffer) == 0


def test_wrong_number_of_answers_is_rejected():
    class Short(ScriptedLabeler):
        def label(self, queries):
            return [Correction({})] * (len(queries) - 1)

    model = make_model(labeler=Short(None))
    with pytest.raises(InvalidCorrectionError, match="one Correction per query: 4 asked, got 3"):
        model.learn(200)
    assert len(model.labeled_buffer) == 0


def test_finetune_reaches_the_target_accuracy(recording_logger):
    logger, writer = recording_logger
    model = make_model(
        queries_per_iteration=0, finetune_schedule="reference", finetune_max_epochs=3000, finetune_learning_rate=1e-3
    )
    model.set_logger(logger)
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, (300, 4)).astype(np.float32)
    labels = (obs[:, 0] + obs[:, 2] > 0).astype(np.int64)
    model.labeled_buffer.add(obs, labels)
    model.finetune_phase()
    logger.dump()
    assert writer.values("train/finetune_accuracy")[-1] >= 0.98
    assert writer.values("train/finetune_epochs")[-1] < 3000
    with th.no_grad():
        predicted = model.q_net(th.as_tensor(obs)).argmax(dim=1).numpy()
    assert np.mean(predicted == labels) >= 0.95


def test_correction_share_makes_finetune_fit_corrections_among_many_all_good_labels(recording_logger):
    # 285 "all good" labels say action 0; 15 corrections say action 1 where obs[0] > 0.8. The plain accuracy of
    # "always 0" is 95%, above a 0.9 target, so the reference stops at once; weighting corrections at half the
    # loss must keep training until the corrections are fit.
    rng = np.random.default_rng(0)
    all_good = rng.uniform(-1, 0.8, (285, 4)).astype(np.float32)
    corrected = rng.uniform(-1, 1, (15, 4)).astype(np.float32)
    corrected[:, 0] = rng.uniform(0.85, 1.0, 15)
    fits = {}
    logger, _ = recording_logger
    for share in (None, 0.5):
        model = make_model(
            queries_per_iteration=0,
            finetune_schedule="reference",
            finetune_max_epochs=2000,
            finetune_learning_rate=1e-3,
            finetune_target_accuracy=0.9,
            correction_share=share,
        )
        model.set_logger(logger)
        model.labeled_buffer.add(all_good, np.zeros(285, np.int64), is_correction=np.zeros(285, np.int64))
        model.labeled_buffer.add(corrected, np.ones(15, np.int64), is_correction=np.ones(15, np.int64))
        with th.no_grad():  # start from "always 0", as an agent whose own action floods the labels
            model.q_net.q_net[-1].bias.copy_(th.tensor([5.0, 0.0]))
        model.finetune_phase()
        with th.no_grad():
            fits[share] = float(np.mean(model.q_net(th.as_tensor(corrected)).argmax(dim=1).numpy() == 1))
    assert fits[None] < 0.5
    assert fits[0.5] >= 0.9


def batch_at(model, positions, envs):
    order = np.argsort(envs, kind="stable")
    positions, envs = positions[order], envs[order]
    return PropagationBatch(transitions_at(model.replay_buffer, positions, envs), positions, envs)


def test_pseudo_labels_use_the_stored_label_not_the_target_network():
    model = make_model(queries_per_iteration=4, use_finetune=False)
    model.learn(200)
    labels = model.labeled_buffer
    linked = np.flatnonzero(labels.env_position[: len(labels)] >= 0)
    assert len(linked) == 4
    batch = batch_at(model, labels.env_position[linked], labels.env_index[linked])
    with th.no_grad():
        target_choice = model.q_net_target(batch.samples.observations).argmax(dim=1).numpy()
    # Make every stored label disagree with the target network: the override must follow the label.
    for position, choice in zip(batch.positions, target_choice, strict=True):
        labels.actions[labels.env_links[position, 0]] = 1 - choice
    np.testing.assert_array_equal(model.pseudo_labels(batch).numpy(), 1 - target_choice)
    # An unlabeled transition keeps the target network's choice.
    unlabeled = batch_at(model, np.setdiff1d(np.arange(200), batch.positions)[:5], np.zeros(5, int))
    with th.no_grad():
        expected = model.q_net_target(unlabeled.samples.observations).argmax(dim=1).numpy()
    np.testing.assert_array_equal(model.pseudo_labels(unlabeled).numpy(), expected)


def test_value_rescaling_trains_q_towards_rescaled_targets_and_is_saved(tmp_path):
    model = make_model(value_rescaling=True, n_steps=1)
    model.learn(200)
    batch = batch_at(model, np.arange(50), np.zeros(50, int))
    q_values = model.q_net(batch.samples.observations)
    q_taken = q_values.gather(1, batch.samples.actions.long())
    with th.no_grad():
        next_q = model.q_net_target(batch.samples.next_observations)
    rescaled = td_loss(q_taken, td_targets(next_q, batch.samples, model.gamma, value_rescaling=True))
    raw = td_loss(q_taken, td_targets(next_q, batch.samples, model.gamma))
    assert not th.isclose(rescaled, raw)
    th.testing.assert_close(model.td_terms(batch, q_values)["td_loss"], rescaled)
    model.save(tmp_path / "model.zip")
    assert ICoPro.load(tmp_path / "model.zip", env=cartpole_zero_proxy()).value_rescaling is True
    assert make_model().value_rescaling is False  # the reference: raw returns


def test_labels_lose_their_link_when_the_replay_buffer_wraps():
    model = make_model(buffer_size=450, propagation_recent_iterations=1)
    model.learn(1000)
    labels = model.labeled_buffer
    assert len(labels) == 5 * 4  # all kept
    linked = labels.env_position[: len(labels)] >= 0
    # Only labels from the transitions still in the 450-slot buffer keep a link.
    assert 0 < linked.sum() < len(labels)
    stored = labels.label_actions_at(labels.env_position[: len(labels)][linked], labels.env_index[: len(labels)][linked])
    np.testing.assert_array_equal(stored, labels.actions[: len(labels)][linked])


def test_cnn_policy_on_images():
    env = FakeImageEnv(screen_height=40, screen_width=40, n_channels=1, discrete=True)
    model = ICoPro(
        "CnnPolicy",
        env,
        labeler=ScriptedLabeler(first_state_correction(2)),
        **{**SMALL_ICOPRO, "steps_per_iteration": 60, "finetune_max_epochs": 5, "buffer_size": 500},
    )
    model.learn(120)
    assert len(model.labeled_buffer) == 8 and model.labeled_buffer.observations.shape[1:] == (1, 40, 40)


def test_two_envs_query_both_and_link_labels_to_their_env():
    env = make_vec_env(cartpole_zero_proxy, n_envs=2, seed=0)
    labeler = ScriptedLabeler(first_state_correction(1))
    model = make_model(env=env, labeler=labeler, queries_per_iteration=20)
    model.learn(800)
    assert {q.env_index for q in labeler.seen} == {0, 1}
    labels = model.labeled_buffer
    n = len(labels)
    linked = labels.env_position[:n] >= 0
    stored = labels.label_actions_at(labels.env_position[:n][linked], labels.env_index[:n][linked])
    np.testing.assert_array_equal(stored, labels.actions[:n][linked])
    for query in labeler.seen:
        column = model.replay_buffer.observations[query.buffer_positions, query.env_index]
        np.testing.assert_array_equal(query.observations, column)


def test_multi_input_policy():
    model = ICoPro(
        "MultiInputPolicy",
        SimpleMultiObsEnv(random_start=True),
        labeler=ScriptedLabeler(first_state_correction(3)),
        **{**SMALL_ICOPRO, "n_steps": 1, "steps_per_iteration": 100},
    )
    model.learn(200)
    assert len(model.labeled_buffer) == 8
    with pytest.raises(ValueError, match="n_steps=1 with MultiInputPolicy"):
        ICoPro("MultiInputPolicy", SimpleMultiObsEnv(), n_steps=5)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"train_freq": 4}, "set steps_per_iteration instead of train_freq"),
        ({"gradient_steps": 0}, "gradient_steps must be -1"),
        ({"segment_length": 300}, "longer than an iteration"),
        ({"buffer_size": 100}, "must exceed steps_per_iteration"),
        ({"queries_per_iteration": -1}, "queries_per_iteration must be >= 0"),
        ({"correction_share": 1.5}, "correction_share must be None or lie in"),
    ],
)
def test_bad_hyperparameters_are_rejected(kwargs, message):
    with pytest.raises(ValueError, match=message):
        make_model(**kwargs)


def test_iteration_must_split_across_envs():
    env = make_vec_env(cartpole_zero_proxy, n_envs=3)
    with pytest.raises(ValueError, match="multiple of the number of envs"):
        make_model(env=env, steps_per_iteration=200)


def test_no_labeler_is_a_clear_error_and_labels_alone_can_train(recording_logger):
    model = ICoPro("MlpPolicy", cartpole_zero_proxy(), **SMALL_ICOPRO)
    with pytest.raises(RuntimeError, match="has no labeler"):
        model.learn(200)
    logger, writer = recording_logger
    model = ICoPro("MlpPolicy", cartpole_zero_proxy(), **{**SMALL_ICOPRO, "queries_per_iteration": 0})
    model.set_logger(logger)
    model.labeled_buffer.add(np.zeros((5, 4), np.float32), np.ones(5, np.int64))
    model.learn(400, log_interval=1)
    assert len(model.labeled_buffer) == 5 and "train/finetune_accuracy" in writer.keys


def test_labeler_through_callback():
    model = ICoPro("MlpPolicy", cartpole_zero_proxy(), seed=0, **SMALL_ICOPRO)
    model.learn(400, callback=LabelerCallback(ScriptedLabeler(first_state_correction(0))), progress_bar=True)
    assert len(model.labeled_buffer) == 8


def test_label_budget_stops_queries():
    labeler = ScriptedLabeler(first_state_correction(0))
    model = make_model(labeler=labeler, max_labels=6)
    model.learn(800)
    assert len(model.labeled_buffer) == 8  # the second batch is kept whole, then no more queries
    assert {q.iteration for q in labeler.seen} == {1, 2}


def test_label_store_gets_answers_before_they_are_used():
    class Store:
        def __init__(self):
            self.calls = []

        def record(self, queries, corrections, labeler_name):
            self.calls.append((len(queries), len(model.labeled_buffer), labeler_name))

    store = Store()
    model = make_model(label_store=store)
    model.learn(400)
    assert store.calls == [(4, 0, "ScriptedLabeler"), (4, 4, "ScriptedLabeler")]


def test_tensorboard_log(tmp_path):
    model = make_model(tensorboard_log=str(tmp_path))
    model.learn(200)
    assert list((tmp_path / "ICoPro_1").glob("events.out.tfevents*"))


def test_save_load_round_trip_keeps_labels_and_training_continues(tmp_path):
    model = make_model()
    model.learn(400)
    path = tmp_path / "model.zip"
    model.save(path)
    with zipfile.ZipFile(path) as archive:
        assert "labeled_buffer.npz" in archive.namelist()
        data = json.loads(archive.read("data"))
        assert "labeler" not in data and "labeled_buffer" not in data

    labeler = ScriptedLabeler(first_state_correction(1))
    loaded = ICoPro.load(path, env=cartpole_zero_proxy(), labeler=labeler)
    for name, tensor in model.policy.state_dict().items():
        th.testing.assert_close(tensor, loaded.policy.state_dict()[name])
    obs = np.random.default_rng(1).uniform(-0.2, 0.2, (20, 4)).astype(np.float32)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    n = len(model.labeled_buffer)
    assert len(loaded.labeled_buffer) == n
    np.testing.assert_array_equal(loaded.labeled_buffer.observations[:n], model.labeled_buffer.observations[:n])
    np.testing.assert_array_equal(loaded.labeled_buffer.actions[:n], model.labeled_buffer.actions[:n])
    assert (loaded.iteration, loaded.num_timesteps, loaded.n_queried_labels) == (2, 400, 8)
    assert loaded.labeler is labeler

    loaded.learn(400, reset_num_timesteps=False)
    assert loaded.iteration == 4 and len(loaded.labeled_buffer) == 16
    np.testing.assert_array_equal(loaded.labeled_buffer.actions[:n], model.labeled_buffer.actions[:n])


def test_save_to_file_object_and_separate_labeled_buffer(tmp_path):
    model = make_model()
    model.learn(200)
    stream = io.BytesIO()
    model.save(stream)
    stream.seek(0)
    loaded = ICoPro.load(stream)
    assert len(loaded.labeled_buffer) == 4
    model.save_labeled_buffer(tmp_path / "labels.npz")
    fresh = make_model()
    fresh.load_labeled_buffer(tmp_path / "labels.npz")
    np.testing.assert_array_equal(fresh.labeled_buffer.actions[:4], model.labeled_buffer.actions[:4])


def test_load_replay_buffer_relinks_labels(tmp_path):
    model = make_model()
    model.learn(200)
    model.save(tmp_path / "m.zip")
    model.save_replay_buffer(tmp_path / "rb.pkl")
    loaded = ICoPro.load(tmp_path / "m.zip", env=cartpole_zero_proxy())
    labels = loaded.labeled_buffer
    positions, envs = labels.env_position[:4], labels.env_index[:4]
    assert (labels.label_actions_at(positions, envs) == -1).all()
    loaded.load_replay_buffer(tmp_path / "rb.pkl")
    np.testing.assert_array_equal(labels.label_actions_at(positions, envs), labels.actions[:4])


def test_the_module_paths_before_the_corrective_package_still_import():
    """Saved models and user code name these paths: they re-export what moved into sb3_icopro.common.corrective."""
    from sb3_icopro.common import corrective, corrective_actor_critic, corrective_dqn, query_selection, segments

    assert corrective_dqn.CorrectiveDQN is corrective.CorrectiveDQN
    assert corrective_dqn.PropagationBatch is corrective.PropagationBatch
    assert corrective_actor_critic.CorrectiveActorCritic is corrective.CorrectiveActorCritic
    assert corrective_actor_critic.LabelBatch is corrective.LabelBatch
    for name in ("CorrectiveAlgorithm", "reject_replaced_keywords", "default_steps_per_iteration", "LABELED_BUFFER_ENTRY"):
        assert hasattr(corrective, name)
    assert segments.Segment is corrective.Segment
    assert query_selection.q_features.__module__ == "sb3_icopro.common.batching"
