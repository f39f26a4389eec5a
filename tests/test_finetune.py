"""The finetune phase's schedules on constructed label sets: what each fits, when each stops, what each costs."""

import numpy as np
import pytest
import torch as th
from conftest import SMALL_ICOPRO, cartpole_zero_proxy
from stable_baselines3.common.logger import Logger

from sb3_icopro import ICoPro


def make_model(**kwargs):
    """A CartPole ICoPro without queries, with the incremental schedule unless ``kwargs`` say otherwise."""
    params = {**SMALL_ICOPRO, "queries_per_iteration": 0, "batch_size": 32, "finetune_schedule": "incremental", **kwargs}
    model = ICoPro("MlpPolicy", cartpole_zero_proxy(), seed=0, **params)
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def separable_labels(n, seed=0):
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-1, 1, (n, 4)).astype(np.float32)
    return obs, (obs[:, 0] + obs[:, 2] > 0).astype(np.int64)


def record_batches(model):
    """Wrap ``model.finetune_step`` so that every batch of label indices it is given is kept, in order."""
    batches = []
    step = model.finetune_step

    def recording(indices):
        batches.append(np.array(indices))
        return step(indices)

    model.finetune_step = recording
    return batches


def old_finetune_phase(model):
    """The finetune loop as it was before the schedules (commit 8f53a5b): epochs over every label until the accuracy
    target or the epoch cap, written out here so that the reference schedule is held to it."""
    labels = model.labeled_buffer
    optimizer = model.policy.optimizer_class(
        model.finetune_parameters(), lr=model.finetune_learning_rate, **model.policy.optimizer_kwargs
    )
    accuracy, epoch = 0.0, 0
    while epoch < model.finetune_max_epochs and accuracy < model.finetune_target_accuracy:
        epoch += 1
        fitted = total = 0.0
        for indices in labels.shuffled_batches(model.batch_size):
            step = model.finetune_step(indices)
            fitted += float(step.fitted.sum())
            total += len(indices)
            model.finetune_gradient_step(optimizer, step.loss)
        accuracy = fitted / total
    return epoch


def test_reference_schedule_makes_the_same_updates_as_before():
    obs, labels = separable_labels(200)
    models = [make_model(finetune_schedule="reference", finetune_max_epochs=10) for _ in range(2)]
    epochs = []
    for model, run in zip(models, (lambda m: m.finetune_phase(), old_finetune_phase), strict=True):
        model.labeled_buffer.add(obs, labels)
        np.random.seed(3)
        th.manual_seed(3)
        epochs.append(run(model))
    reference, old = models
    assert reference.n_finetune_updates == epochs[1] * 7  # 200 labels: 7 batches of 32 an epoch
    for new_param, old_param in zip(reference.q_net.parameters(), old.q_net.parameters(), strict=True):
        assert th.equal(new_param, old_param)


def test_incremental_pass_holds_every_new_label_once_and_fills_batches_with_old_ones():
    obs, labels = separable_labels(150)
    model = make_model(finetune_max_passes=1, finetune_new_share=0.5)
    model.labeled_buffer.add(obs[:100], labels[:100])
    model.finetune_phase()  # the first phase: every label is new
    assert model.n_finetuned_labels == 100
    model.labeled_buffer.add(obs[100:], labels[100:])
    batches = record_batches(model)
    model.finetune_phase()
    assert len(batches) == 4  # 50 new labels in chunks of 16 (half of 32)
    new = np.concatenate([batch[batch >= 100] for batch in batches])
    assert sorted(new.tolist()) == list(range(100, 150))  # each new label exactly once
    assert all(len(batch) == 32 for batch in batches)
    assert all(len(batch[batch >= 100]) <= 16 for batch in batches)
    old = np.concatenate([batch[batch < 100] for batch in batches])
    assert len(old) == 4 * 32 - 50 and old.min() >= 0


def test_incremental_first_phase_uses_whole_batches_of_new_labels():
    obs, labels = separable_labels(70)
    model = make_model(finetune_max_passes=1)
    model.labeled_buffer.add(obs, labels)
    batches = record_batches(model)
    model.finetune_phase()
    assert [len(batch) for batch in batches] == [32, 32, 6]
    assert sorted(np.concatenate(batches).tolist()) == list(range(70))


def test_incremental_makes_no_update_without_new_labels():
    obs, labels = separable_labels(50)
    model = make_model(finetune_max_passes=5)
    model.labeled_buffer.add(obs, labels)
    model.finetune_phase()
    updates = model.n_finetune_updates
    assert updates > 0
    model.finetune_phase()
    assert model.n_finetune_updates == updates
    reference = make_model(finetune_schedule="reference", finetune_max_epochs=2, finetune_target_accuracy=1.0)
    reference.labeled_buffer.add(obs, labels)
    reference.finetune_phase()
    reference.finetune_phase()  # the reference refits every label every phase
    assert reference.n_finetune_updates == 2 * 2 * 2  # 2 phases x 2 epochs x 2 batches of 32


@pytest.mark.parametrize("schedule", ["incremental", "reference"])
def test_stops_after_the_pass_that_reaches_the_target(schedule, recording_logger):
    logger, writer = recording_logger
    obs, _ = separable_labels(64)
    model = make_model(finetune_schedule=schedule, finetune_max_passes=50, finetune_max_epochs=50)
    model.set_logger(logger)
    with th.no_grad():  # labels that the network already fits: its own greedy actions
        greedy = model.q_net(th.as_tensor(obs)).argmax(dim=1).numpy()
    model.labeled_buffer.add(obs, greedy)
    model.finetune_phase()
    logger.dump()
    assert writer.values("train/finetune_updates")[-1] == 2  # one pass: two batches of 32
    assert writer.values("train/finetune_accuracy")[-1] >= 0.98


@pytest.mark.parametrize("schedule", ["incremental", "reference"])
def test_runs_every_pass_when_the_labels_cannot_be_fitted_and_patience_stops_it(schedule, recording_logger):
    logger, writer = recording_logger
    # One state labeled 0 and 1 alike, in one batch of 64: every pass fits exactly half of the labels.
    obs = np.zeros((64, 4), np.float32)
    labels = np.arange(64) % 2
    passes_key = "train/finetune_passes" if schedule == "incremental" else "train/finetune_epochs"
    for patience, expected in ((None, 7), (2, 3)):  # with patience, the best pass (the first) and two more
        model = make_model(
            finetune_schedule=schedule,
            finetune_max_passes=7,
            finetune_max_epochs=7,
            finetune_patience=patience,
            batch_size=64,
        )
        model.set_logger(logger)
        model.labeled_buffer.add(obs, labels)
        model.finetune_phase()
        logger.dump()
        assert writer.values(passes_key)[-1] == expected
        assert writer.values("train/finetune_updates")[-1] == expected
        assert writer.values("train/finetune_accuracy")[-1] == 0.5


def test_incremental_fits_new_labels_and_keeps_old_ones():
    obs, labels = separable_labels(400)
    model = make_model(finetune_max_passes=200, finetune_learning_rate=1e-3)
    for begin in range(0, 400, 100):
        model.labeled_buffer.add(obs[begin : begin + 100], labels[begin : begin + 100])
        model.finetune_phase()
    with th.no_grad():
        predicted = model.q_net(th.as_tensor(obs)).argmax(dim=1).numpy()
    assert np.mean(predicted[:100] == labels[:100]) >= 0.9  # the first labels, old for three phases
    assert np.mean(predicted == labels) >= 0.9


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"finetune_schedule": "epochs"}, "finetune_schedule"),
        ({"finetune_max_passes": 0}, "finetune_max_passes"),
        ({"finetune_new_share": 0.0}, "finetune_new_share"),
        ({"finetune_new_share": 1.5}, "finetune_new_share"),
        ({"finetune_patience": 0}, "finetune_patience"),
    ],
)
def test_bad_finetune_parameters_are_rejected(kwargs, message):
    with pytest.raises(ValueError, match=message):
        make_model(**kwargs)


def test_reference_is_the_default_and_each_schedule_has_its_learning_rate():
    reference = ICoPro("MlpPolicy", cartpole_zero_proxy(), **SMALL_ICOPRO)
    assert reference.finetune_schedule == "reference" and reference.finetune_learning_rate == 1e-4
    incremental = make_model()
    assert incremental.finetune_learning_rate == 1e-3
    assert make_model(finetune_learning_rate=3e-4).finetune_learning_rate == 3e-4


def test_schedule_survives_save_and_load(tmp_path):
    obs, labels = separable_labels(40)
    model = make_model(finetune_schedule="reference", finetune_patience=3)
    model.labeled_buffer.add(obs, labels)
    model.finetune_phase()
    model.save(tmp_path / "model.zip")
    loaded = ICoPro.load(tmp_path / "model.zip", env=cartpole_zero_proxy())
    assert loaded.finetune_schedule == "reference"
    assert loaded.finetune_patience == 3
    assert loaded.n_finetuned_labels == 40
