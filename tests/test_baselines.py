"""PVP, RLIF and DQfD: their losses by hand, smoke runs, save/load, and which reward each really uses."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import SMALL_ICOPRO, ScriptedLabeler, cartpole_zero_proxy, first_state_correction
from stable_baselines3.common.envs import FakeImageEnv
from torch.nn import functional as F

from sb3_icopro import PVP, RLIF, DQfD, ICoPro
from sb3_icopro.common.corrective import PropagationBatch
from sb3_icopro.common.replay import transitions_at
from sb3_icopro.envs import ProxyRewardWrapper
from sb3_icopro.pvp import pvp_loss

ALGOS = [ICoPro, PVP, RLIF, DQfD]


def alternating_labeler():
    """Corrects step 0 to the agent's action plus one (the other action on CartPole) on even calls, says "all good"
    on odd ones. (``1 - action`` was outside FakeImageEnv's six actions, whose random observations are unseeded.)"""
    from sb3_icopro.labelers import Correction

    calls = []

    def answer(query):
        calls.append(query)
        return Correction({0: (int(query.actions[0]) + 1) % query.n_actions}) if len(calls) % 2 else Correction({})

    return ScriptedLabeler(answer)


def small(algo, env=None, labeler=None, **kwargs):
    params = {**SMALL_ICOPRO, **kwargs}
    if algo is RLIF:
        params["n_steps"] = 1
    if not issubclass(algo, ICoPro):
        params.pop("finetune_max_epochs")
    labeler = labeler or alternating_labeler()
    return algo("MlpPolicy", env or cartpole_zero_proxy(), labeler=labeler, seed=0, **params)


def test_pvp_loss_by_hand():
    q = th.tensor([[0.5, -0.2, 2.0], [1.0, 0.0, 0.0]])
    labels = th.tensor([0, 1])
    agent = th.tensor([2, 1])  # row 0 was corrected (agent took 2), row 1 is an "all good" label
    expected = ((0.5 - 1) ** 2 + (2.0 + 1) ** 2 + (0.0 - 1) ** 2) / 2
    assert th.isclose(pvp_loss(q, labels, agent), th.tensor(expected))
    unknown = th.tensor([-1, -1])
    assert th.isclose(pvp_loss(q, labels, unknown), th.tensor(((0.5 - 1) ** 2 + 1.0) / 2))


def labeled_batch(model):
    labels = model.labeled_buffer
    n = len(labels)
    linked = labels.env_position[:n] >= 0
    positions = np.concatenate([labels.env_position[:n][linked], np.arange(150, 160)])
    envs = np.zeros(len(positions), dtype=np.int64)
    return PropagationBatch(transitions_at(model.replay_buffer, positions, envs), positions, envs)


def test_rlif_td_target_by_hand():
    model = small(RLIF)
    model.learn(200)
    batch = labeled_batch(model)
    corrected = model.labeled_buffer.corrected_at(batch.positions, batch.env_indices)
    assert 0 < corrected.sum() < len(corrected)  # corrections and "all good" labels both present
    samples = batch.samples
    with th.no_grad():
        q_taken = model.q_net(samples.observations).gather(1, samples.actions.long())
        next_q = model.q_net_target(samples.next_observations).max(dim=1, keepdim=True).values
        reward = th.as_tensor(-1.0 * corrected, dtype=th.float32).view(-1, 1)
        expected = F.smooth_l1_loss(q_taken, reward + (1 - samples.dones) * 0.99 * next_q)
        assert th.isclose(model.propagation_loss(batch)["td_loss"], expected)
    with pytest.raises(ValueError, match="1-step TD only"):
        RLIF("MlpPolicy", cartpole_zero_proxy(), n_steps=3)


def test_pvp_td_uses_zero_reward_and_proxy_values_on_labels():
    model = small(PVP)
    model.learn(200)
    batch = labeled_batch(model)
    with th.no_grad():
        terms = model.propagation_loss(batch)
        samples = batch.samples
        q_taken = model.q_net(samples.observations).gather(1, samples.actions.long())
        next_q = model.q_net_target(samples.next_observations).max(dim=1, keepdim=True).values
        expected = F.smooth_l1_loss(q_taken, (1 - samples.dones) * 0.99 * next_q)
    assert set(terms) == {"td_loss", "td_n_step_loss", "proxy_value_loss"}
    assert th.isclose(terms["td_loss"], expected)


def test_dqfd_is_td_plus_label_margin_without_phases(recording_logger):
    logger, writer = recording_logger
    model = small(DQfD)
    model.set_logger(logger)
    model.learn(600, log_interval=1)
    assert {"train/td_loss", "train/td_n_step_loss", "train/label_margin_loss"} <= writer.keys
    assert not {k for k in writer.keys if "finetune" in k or "pseudo" in k}
    assert model.label_weight == 1.0
    with pytest.raises(ValueError, match="DQfD has no finetune"):
        DQfD("MlpPolicy", cartpole_zero_proxy(), use_finetune=True)


@pytest.mark.parametrize("algo", ALGOS)
def test_smoke_on_images_and_save_load(algo, tmp_path):
    env = FakeImageEnv(screen_height=40, screen_width=40, n_channels=1, discrete=True)
    model = small(algo, env=env, steps_per_iteration=60, finetune_max_epochs=5, buffer_size=500)
    model.learn(120)
    assert len(model.labeled_buffer) > 0
    model.save(tmp_path / "model.zip")
    loaded = algo.load(tmp_path / "model.zip", env=env)
    assert type(loaded) is algo and len(loaded.labeled_buffer) == len(model.labeled_buffer)
    obs = np.stack([env.observation_space.sample() for _ in range(5)])
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])


def scaled_cartpole(scale):
    return ProxyRewardWrapper(gym.make("CartPole-v1"), lambda obs, action, reward, *_: scale * reward)


@pytest.mark.parametrize(("algo", "uses_reward"), [(PVP, False), (RLIF, False), (DQfD, True), (ICoPro, True)])
def test_which_algorithms_use_the_proxy_reward(algo, uses_reward):
    """Scaling the proxy reward by 1000 changes nothing for PVP and RLIF, and changes DQfD and ICoPro."""
    parameters = []
    for scale in (1.0, 1000.0):
        labeler = ScriptedLabeler(first_state_correction(0))
        model = small(algo, env=scaled_cartpole(scale), labeler=labeler, finetune_max_epochs=5)
        model.learn(400)
        parameters.append(th.nn.utils.parameters_to_vector(model.q_net.parameters()).detach())
    assert th.equal(parameters[0], parameters[1]) is not uses_reward


@pytest.mark.parametrize(("algo", "uses_action"), [(RLIF, False), (PVP, True), (DQfD, True), (ICoPro, True)])
def test_which_algorithms_use_the_corrective_action(algo, uses_action):
    """RLIF learns only where the labeler corrected, so corrections of the same states to another action (what a
    noisy labeler's random actions are) train it bit for bit the same; the others learn the action."""
    parameters = []
    for action in (0, 1):
        model = small(algo, labeler=ScriptedLabeler(first_state_correction(action)), finetune_max_epochs=5)
        model.learn(400)
        assert model.labeled_buffer.n_corrections > 0
        parameters.append(th.nn.utils.parameters_to_vector(model.q_net.parameters()).detach())
    assert th.equal(parameters[0], parameters[1]) is not uses_action


def test_dqfd_loss_by_hand():
    """DQfD's step: Huber TD (1-step and n-step, proxy reward) + 1.0 x the margin loss on sampled labels."""
    model = small(DQfD)
    model.learn(200)
    batch = labeled_batch(model)
    np.random.seed(3)
    with th.no_grad():
        terms = model.propagation_loss(batch)
    np.random.seed(3)  # the label term draws the same labels again
    indices = np.random.randint(0, len(model.labeled_buffer), size=model.batch_size)
    observations, labels = model.labeled_buffer.get(indices)
    with th.no_grad():
        q = model.q_net(observations).numpy()
        samples = batch.samples
        q_taken = model.q_net(samples.observations).gather(1, samples.actions.long())
        expected_td = {}
        for name, sample in [("td_loss", samples), ("td_n_step_loss", batch.n_step_samples(model))]:
            discount = 0.99 if sample.discounts is None else sample.discounts
            next_q = model.q_net_target(sample.next_observations).max(dim=1, keepdim=True).values
            expected_td[name] = F.smooth_l1_loss(q_taken, sample.rewards + (1 - sample.dones) * discount * next_q)
    labels = labels.numpy()
    rows = np.arange(len(q))
    with_margin = q + model.margin * (np.arange(q.shape[1])[None] != labels[:, None])
    expected_margin = np.mean(with_margin.max(axis=1) - q[rows, labels])
    assert set(terms) == {"td_loss", "td_n_step_loss", "label_margin_loss"}
    for name, value in expected_td.items():
        assert th.isclose(terms[name], value)
    assert np.isclose(terms["label_margin_loss"].item(), expected_margin, rtol=1e-5)


# DQN's keywords ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize(("keyword", "value"), [("train_freq", 4), ("target_update_interval", 500)])
def test_dqn_keywords_the_iteration_replaces_are_clear_errors(algo, keyword, value, tmp_path):
    message = rf"{algo.__name__} .*: set steps_per_iteration.* instead of {keyword} \(got {keyword}={value}\)"
    with pytest.raises(ValueError, match=message):
        algo("MlpPolicy", cartpole_zero_proxy(), **{keyword: value})
    small(algo, steps_per_iteration=100).save(tmp_path / "model.zip")
    with pytest.raises(ValueError, match=message):
        algo.load(tmp_path / "model.zip", **{keyword: value})


def test_every_dqn_keyword_is_taken_or_named_in_the_error():
    """Each of SB3 DQN's constructor keywords is a CorrectiveDQN keyword; those the iteration replaces are listed."""
    import inspect

    from stable_baselines3 import DQN

    from sb3_icopro.common.corrective import REPLACED_DQN_KEYWORDS, CorrectiveDQN

    ours = inspect.signature(CorrectiveDQN.__init__).parameters
    assert set(inspect.signature(DQN.__init__).parameters) <= set(ours)
    assert set(REPLACED_DQN_KEYWORDS) == {"train_freq", "target_update_interval"}
    assert all(ours[name].default is None for name in REPLACED_DQN_KEYWORDS)


@pytest.mark.parametrize("algo", ALGOS)
def test_no_dead_target_update_interval(algo, tmp_path):
    model = small(algo, steps_per_iteration=100)
    assert not hasattr(model, "target_update_interval")
    model.target_update_interval = 10_000  # as DQN's __init__ left it in models saved by sb3-icopro 0.1.0
    model.save(tmp_path / "model.zip")
    loaded = algo.load(tmp_path / "model.zip", env=cartpole_zero_proxy())
    assert not hasattr(loaded, "target_update_interval")


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize(("buffer_size", "n_envs", "steps_per_iteration"), [(250, 1, 125), (500, 2, 250), (1500, 3, 750)])
def test_default_iteration_fits_a_small_buffer(algo, buffer_size, n_envs, steps_per_iteration):
    """As SB3's own tests build a DQN: a small buffer, learning_starts=100, no other setting."""
    from stable_baselines3.common.env_util import make_vec_env

    env = make_vec_env(cartpole_zero_proxy, n_envs=n_envs)
    kwargs = {"n_steps": 1} if algo is RLIF else {"finetune_max_epochs": 5} if issubclass(algo, ICoPro) else {}
    model = algo("MlpPolicy", env, buffer_size=buffer_size, learning_starts=100, labeler=alternating_labeler(), **kwargs)
    assert model.steps_per_iteration == steps_per_iteration
    model.learn(2 * steps_per_iteration)
    assert model.iteration == 2 and len(model.labeled_buffer) > 0


def test_default_iteration_of_a_large_buffer_and_what_a_too_small_one_says():
    assert ICoPro("MlpPolicy", cartpole_zero_proxy(), buffer_size=2000).steps_per_iteration == 1000
    assert ICoPro("MlpPolicy", cartpole_zero_proxy()).steps_per_iteration == 1000
    with pytest.raises(ValueError, match=r"buffer_size \(500\) must exceed steps_per_iteration \(1000\).*e\.g\. to 250"):
        ICoPro("MlpPolicy", cartpole_zero_proxy(), buffer_size=500, steps_per_iteration=1000)
    with pytest.raises(ValueError, match=r"buffer_size \(1\) is too small for 1 envs.*buffer_size >= 2"):
        ICoPro("MlpPolicy", cartpole_zero_proxy(), buffer_size=1)
