"""The DQN cases of SB3's own tests (tests/test_run.py, test_save_load.py, test_spaces.py), run as a user would run them
against the package's DQN-family algorithms. Where the package differs by design (docs/icopro.md, "Against SB3's DQN
tests"), the test asserts the documented behaviour instead. Cases already covered elsewhere are not repeated here."""

from __future__ import annotations

import pathlib
import re
import warnings
from collections import OrderedDict
from copy import deepcopy
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import SMALL_ICOPRO, ScriptedLabeler, cartpole_zero_proxy, first_state_correction
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import FakeImageEnv
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_icopro import PVP, RLIF, DQfD, ICoPro

ALGORITHMS = [ICoPro, PVP, RLIF, DQfD]
ROOT = pathlib.Path(__file__).resolve().parents[1]
by_name = pytest.mark.parametrize("algorithm", ALGORITHMS, ids=lambda cls: cls.__name__)


def tiny(algorithm: type[ICoPro], **overrides: Any) -> dict[str, Any]:
    """SMALL_ICOPRO cut to 64-step iterations and a 16-unit network, with what each algorithm takes."""
    kwargs: dict[str, Any] = {
        **SMALL_ICOPRO,
        "steps_per_iteration": 64,
        "queries_per_iteration": 2,
        "buffer_size": 500,
        "finetune_max_epochs": 5,
        "policy_kwargs": {"net_arch": [16]},
        "seed": 0,
        **overrides,
    }
    if algorithm is RLIF:
        kwargs["n_steps"] = 1  # RLIF is 1-step by design
    if not issubclass(algorithm, ICoPro):
        kwargs.pop("finetune_max_epochs")
    return kwargs


def labeler() -> ScriptedLabeler:
    return ScriptedLabeler(first_state_correction(1))


def observations_of(env: DummyVecEnv, n: int = 10) -> np.ndarray:
    env.reset()
    return np.concatenate([env.step(np.array([env.action_space.sample()]))[0] for _ in range(n)])


# tests/test_run.py -------------------------------------------------------------------------------------------------
@by_name
def test_offpolicy_multi_env_runs_whole_iterations(algorithm):
    """SB3 trains every ``train_freq`` steps and stops at ``total_timesteps``; here learn() runs whole iterations."""
    env = make_vec_env(lambda: gym.wrappers.TimeLimit(cartpole_zero_proxy(), 50), n_envs=2)
    model = algorithm("MlpPolicy", env, labeler=labeler(), verbose=1, learning_rate=3e-4, **tiny(algorithm))
    model.learn(total_timesteps=3)
    assert (model.num_timesteps, model.iteration) == (64, 1)
    assert model._n_updates > 0


@by_name
def test_several_envs_do_not_warn_about_target_update_interval(algorithm):
    """SB3's DQN warns when n_envs exceeds target_update_interval; the target is synced once per iteration here."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        algorithm("MlpPolicy", make_vec_env(cartpole_zero_proxy, n_envs=2), labeler=labeler(), **tiny(algorithm))


# tests/test_save_load.py -------------------------------------------------------------------------------------------
@by_name
def test_set_parameters_rejects_what_does_not_match_and_changes_what_does(algorithm):
    model = algorithm("MlpPolicy", cartpole_zero_proxy(), labeler=labeler(), **tiny(algorithm))
    model.learn(64)
    original = deepcopy(model.get_parameters())
    with pytest.raises(ValueError):
        model.set_parameters({**original, "not_an_object": {}}, exact_match=False)
    with pytest.raises(ValueError):
        model.set_parameters(dict(list(original.items())[:-1]), exact_match=True)
    with pytest.raises(RuntimeError):
        model.set_parameters({name: OrderedDict(list(p.items())[:-1]) for name, p in original.items()}, exact_match=True)

    changed = {
        name: params
        if "optim" in name
        else OrderedDict((key, th.rand_like(value)) for key, value in list(params.items())[:-1])
        for name, params in original.items()
    }
    model.set_parameters(changed, exact_match=False)
    now = model.get_parameters()
    for name, params in original.items():
        if "optim" in name:
            continue
        *changed_keys, kept_key = params
        assert th.equal(params[kept_key], now[name][kept_key])
        assert not any(th.equal(params[key], now[name][key]) for key in changed_keys)


def available_devices() -> list[str]:
    return ["auto", "cpu", *(["cuda"] if th.cuda.is_available() else [])]


@by_name
def test_load_on_every_device_predicts_the_same_and_learns_on(algorithm, tmp_path):
    env = DummyVecEnv([cartpole_zero_proxy])
    model = algorithm("MlpPolicy", env, labeler=labeler(), learning_rate=1e-3, **tiny(algorithm))
    model.learn(128)
    observations = observations_of(env)
    actions, _ = model.predict(observations, deterministic=True)
    params = model.get_parameters()
    model.save(tmp_path / "model.zip")

    for device in available_devices():
        loaded = algorithm.load(str(tmp_path / "model.zip"), env=env, device=device, labeler=labeler())
        expected = th.device("cuda" if device == "cuda" or (device == "auto" and th.cuda.is_available()) else "cpu")
        assert loaded.device.type == loaded.policy.device.type == expected.type
        for name, tensors in loaded.get_parameters().items():
            if "optim" not in name:
                for key, tensor in tensors.items():
                    th.testing.assert_close(tensor.cpu(), params[name][key].cpu())
        np.testing.assert_array_equal(loaded.predict(observations, deterministic=True)[0], actions)
        loaded.learn(64)
        # learn() restarts the step counter; the iteration counter continues, as the labels' iterations do (docs/zoo.md)
        assert (loaded.num_timesteps, loaded.iteration) == (64, 3)


@by_name
def test_a_compiled_policy_saves_and_loads(algorithm, tmp_path):
    model = algorithm("MlpPolicy", cartpole_zero_proxy(), labeler=labeler(), **tiny(algorithm))
    model.save(tmp_path / "model.zip")
    loaded = algorithm.load(tmp_path / "model.zip")
    loaded.policy = th.compile(loaded.policy)
    loaded.save(tmp_path / "model.zip")
    assert len(algorithm.load(tmp_path / "model.zip").labeled_buffer) == 0


@by_name
def test_set_env_and_load_with_another_env(algorithm, tmp_path):
    """As SB3's test_set_env, with ``total_timesteps`` a whole iteration (64 steps, 32 per env with two envs)."""
    one, other, plain = DummyVecEnv([cartpole_zero_proxy]), DummyVecEnv([cartpole_zero_proxy]), cartpole_zero_proxy()
    two = DummyVecEnv([cartpole_zero_proxy, cartpole_zero_proxy])
    model = algorithm("MlpPolicy", one, labeler=labeler(), **tiny(algorithm))
    model.learn(64)
    model.set_env(other, force_reset=True)
    assert model._last_obs is None
    model.learn(64, reset_num_timesteps=True)
    assert model.num_timesteps == 64
    model.set_env(plain)
    model.learn(64)
    with pytest.raises(AssertionError):
        model.set_env(two)
    model.set_env(model.get_env(), force_reset=False)
    assert model._last_obs is not None
    model.learn(64, reset_num_timesteps=False)
    assert model.num_timesteps == 128

    current = model.get_env()
    model.save(tmp_path / "model.zip")
    loaded = algorithm.load(tmp_path / "model.zip", env=current, force_reset=False, labeler=labeler())
    assert loaded._last_obs is not None
    loaded.learn(64, reset_num_timesteps=False)
    assert loaded.num_timesteps == 192
    loaded = algorithm.load(tmp_path / "model.zip", env=plain, force_reset=True, labeler=labeler())
    assert loaded._last_obs is None
    loaded.learn(64, reset_num_timesteps=False)
    assert loaded.num_timesteps == 192
    loaded = algorithm.load(tmp_path / "model.zip", env=two, labeler=labeler())
    loaded.learn(64)
    assert loaded.num_timesteps == 64 and len(loaded.labeled_buffer) > len(model.labeled_buffer)


@by_name
def test_exclude_include_and_custom_objects(algorithm, tmp_path):
    """SB3's exclude/include/custom_objects, and what stays out by design: the labeler (pass it again on load)."""
    model = algorithm("MlpPolicy", cartpole_zero_proxy(), labeler=labeler(), verbose=2, tau=0.5, **tiny(algorithm))
    model.save(tmp_path / "model", exclude=["verbose"])
    loaded = algorithm.load(tmp_path / "model.zip")
    assert loaded.verbose != 2 and loaded.labeler is None
    assert (loaded.steps_per_iteration, loaded.tau) == (64, 0.5)  # as SB3 checks target_update_interval
    model.save(tmp_path / "model", exclude=["verbose"], include=["verbose"])
    loaded = algorithm.load(tmp_path / "model.zip", custom_objects={"learning_rate": 2e-5, "dummy": 1.0})
    assert loaded.verbose == 2 and loaded.learning_rate == 2e-5 and not hasattr(loaded, "dummy")
    assert loaded.labeler is None


@pytest.mark.filterwarnings("error")
@by_name
def test_save_and_load_leave_no_file_open(algorithm, tmp_path):
    model = algorithm("MlpPolicy", cartpole_zero_proxy(), labeler=labeler(), **tiny(algorithm))
    for path in (tmp_path / "model", str(tmp_path / "model")):
        model.save(path)
        algorithm.load(path, device="cpu")
        model.save_replay_buffer(path)
        model.load_replay_buffer(path)


@pytest.mark.parametrize("reset_num_timesteps", [False, True])
def test_memory_saving_buffer_warns_only_when_a_new_learn_truncates_it(reset_num_timesteps, recwarn):
    kwargs = tiny(ICoPro, n_steps=1, optimize_memory_usage=True, replay_buffer_kwargs={"handle_timeout_termination": False})
    model = ICoPro("MlpPolicy", cartpole_zero_proxy(), labeler=labeler(), **kwargs)
    model.learn(64)
    model.learn(64, reset_num_timesteps=reset_num_timesteps)
    truncated = [w for w in recwarn.list if "The last trajectory in the replay buffer will be truncated" in str(w.message)]
    assert len(truncated) == int(reset_num_timesteps)


@pytest.mark.parametrize("policy", ["MlpPolicy", "CnnPolicy"])
def test_q_net_and_policy_save_and_load_alone(policy, tmp_path):
    if policy == "CnnPolicy":
        env = DummyVecEnv([lambda: FakeImageEnv(screen_height=40, screen_width=40, n_channels=2, discrete=True)])
        policy_kwargs: dict[str, Any] = {"features_extractor_kwargs": {"features_dim": 32}}
    else:
        env = DummyVecEnv([cartpole_zero_proxy])
        policy_kwargs = {"net_arch": [16]}
    model = ICoPro(policy, env, labeler=labeler(), **tiny(ICoPro, buffer_size=200, policy_kwargs=policy_kwargs))
    model.learn(64)
    observations = observations_of(env)
    for network in (model.q_net, model.policy):
        network.save(tmp_path / "network.pkl")
        loaded = type(network).load(tmp_path / "network.pkl")
        for key, tensor in network.state_dict().items():
            th.testing.assert_close(loaded.state_dict()[key], tensor)
        np.testing.assert_array_equal(
            loaded.predict(observations, deterministic=True)[0], network.predict(observations, deterministic=True)[0]
        )


def test_a_learning_rate_schedule_is_cast_to_float_and_survives_save(tmp_path):
    model = ICoPro(
        "MlpPolicy", cartpole_zero_proxy(), labeler=labeler(), learning_rate=lambda t: t * np.sin(1.0), **tiny(ICoPro)
    )
    model.save(tmp_path / "model.zip")
    for each in (model, ICoPro.load(tmp_path / "model.zip")):
        assert type(each.lr_schedule(1.0)) is float
        assert np.isclose(each.lr_schedule(0.5), 0.5 * np.sin(1.0))


# tests/test_spaces.py ----------------------------------------------------------------------------------------------
class MultiBinaryGrid(gym.Env):
    """A 3 x 2 MultiBinary observation (tests/test_spaces.py covers flat ones), 4 actions, 100-step episodes."""

    observation_space = spaces.MultiBinary((3, 2))
    action_space = spaces.Discrete(4)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.observation_space.seed(seed)
        return self.observation_space.sample(), {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        return self.observation_space.sample(), 0.0, False, False, {}


@by_name
def test_two_dimensional_multi_binary_observations_learn_and_evaluate(algorithm):
    env = gym.wrappers.TimeLimit(MultiBinaryGrid(), max_episode_steps=100)
    model = algorithm("MlpPolicy", env, labeler=labeler(), gamma=0.5, **tiny(algorithm))
    model.learn(128)
    mean, _ = evaluate_policy(model, env, n_eval_episodes=2, warn=False)
    assert mean == 0.0


# docs/icopro.md -----------------------------------------------------------------------------------------------------
def test_the_docs_list_the_differences_and_every_test_they_cite_exists():
    docs = (ROOT / "docs" / "icopro.md").read_text()
    heading = "## Against SB3's DQN tests\n"
    assert heading in docs, "docs/icopro.md has no section 'Against SB3's DQN tests'"
    section = docs.split(heading, 1)[1].split("\n## ", 1)[0]
    cited = re.findall(r"tests/(\w+\.py)::(\w+)", section)
    assert {"test_sb3_dqn_tests.py", "test_spaces.py", "test_icopro.py", "test_vec_envs.py"} <= {file for file, _ in cited}
    for file, name in cited:
        assert f"def {name}(" in (ROOT / "tests" / file).read_text(), f"docs/icopro.md cites a missing test {file}::{name}"
