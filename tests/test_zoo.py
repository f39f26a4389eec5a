"""rl-zoo3 integration: object specs, the algorithm registry, acting-only loading, and every zoo_configs/ entry."""

from __future__ import annotations

import argparse
import collections
import math
import pathlib

import gymnasium as gym
import numpy as np
import optuna
import pytest
import rl_zoo3.exp_manager
import rl_zoo3.hyperparams_opt
import rl_zoo3.train
import rl_zoo3.utils
import torch as th
import yaml
from stable_baselines3 import DQN
from stable_baselines3.common.atari_wrappers import EpisodicLifeEnv
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import load_results

import sb3_icopro.envs  # noqa: F401  (registers the ids)
from sb3_icopro import ICoPro, LabelerCallback, OracleLabeler
from sb3_icopro.callbacks import TrueRewardEvalCallback, TrueRewardLoggerCallback
from sb3_icopro.common.frame_buffer import FrameStackReplayBuffer
from sb3_icopro.common.torch_layers import SmallAtariCNN
from sb3_icopro.envs import PROXY_RETURN_KEY, TRUE_REWARD_KEY, ProxyRewardWrapper, TrueRewardMonitor
from sb3_icopro.experts import CartPoleExpert
from sb3_icopro.labelers import Labeler
from sb3_icopro.zoo import ALGOS, acting_class, build_from_spec, import_object, load_for_acting, register_algos
from sb3_icopro.zoo.experiment import CONFIG_DIR, ICoProExperimentManager
from sb3_icopro.zoo.optimize import NET_ARCH, SAMPLERS, convert_corrective_params, fitted_to_run

CARTPOLE = "sb3_icopro/CartPoleZeroProxy-v1"
CARTPOLE_LABELER = {
    "class": "sb3_icopro.labelers.OracleLabeler",
    "kwargs": {"model": {"class": "sb3_icopro.experts.CartPoleExpert"}, "corrections_per_segment": 2},
}


class PlaceholderLabeler(Labeler):
    """Stands in for a labeler an entry leaves to the command line (never asked here)."""

    def label(self, queries):
        raise AssertionError("not asked in these tests")


PLACEHOLDER_LABELER = {"class": "test_zoo.PlaceholderLabeler"}


# ---------------------------------------------------------------------------------------------------------- specs
def test_build_nested_spec():
    labeler = build_from_spec(CARTPOLE_LABELER)
    assert isinstance(labeler, OracleLabeler) and isinstance(labeler.model, CartPoleExpert)
    assert labeler.corrections_per_segment == 2


def test_spec_method_args_and_plain_values():
    built = build_from_spec({"class": "collections.OrderedDict", "method": "fromkeys", "args": [["a", "b"], 1]})
    assert built == collections.OrderedDict(a=1, b=1)
    assert build_from_spec({"x": [1, {"class": "builtins.float", "args": ["2"]}]}) == {"x": [1, 2.0]}
    assert build_from_spec("__import__('os').getcwd()") == "__import__('os').getcwd()"  # never evaluated


def test_import_object_paths():
    assert import_object("sb3_icopro.labelers.OracleLabeler") is OracleLabeler
    assert import_object("sb3_icopro.labelers:OracleLabeler") is OracleLabeler
    assert import_object("sb3_icopro.labelers.OracleLabeler.label") is OracleLabeler.label
    with pytest.raises(ModuleNotFoundError, match="no_such_module"):
        import_object("sb3_icopro.no_such_module.Thing")
    with pytest.raises(ImportError, match="NoSuchLabeler"):
        import_object("sb3_icopro.labelers.NoSuchLabeler")


def test_spec_errors_are_clear():
    with pytest.raises(ValueError, match="kwarg"):
        build_from_spec({"class": "sb3_icopro.experts.CartPoleExpert", "kwarg": {}})
    with pytest.raises(ValueError, match="args must be a list"):
        build_from_spec({"class": "builtins.float", "args": "2"})
    with pytest.raises(ValueError, match="call must be true or false"):
        build_from_spec({"class": "builtins.float", "call": "no"})
    with pytest.raises(ValueError, match="takes no args or kwargs"):
        build_from_spec({"class": "builtins.float", "call": False, "args": ["2"]})


def test_spec_with_call_false_is_the_class_itself():
    assert build_from_spec({"class": "sb3_icopro.common.torch_layers.SmallAtariCNN", "call": False}) is SmallAtariCNN
    assert build_from_spec({"class": "builtins.dict", "method": "fromkeys", "call": False}) == dict.fromkeys
    point = collections.namedtuple("point", "x y")(1, 2)
    assert build_from_spec({"a": point})["a"] is point  # named tuples are values, not lists to walk


# ------------------------------------------------------------------------------------------------------- registry
@pytest.fixture
def restore_algos():
    yield
    register_algos()


def test_register_algos_updates_every_rl_zoo3_table(restore_algos):
    register_algos()
    for module in (rl_zoo3, rl_zoo3.utils, rl_zoo3.exp_manager, rl_zoo3.train):
        assert module.ALGOS["icopro"] is ICoPro
    actor = acting_class(ICoPro)
    register_algos({"icopro": actor})
    assert rl_zoo3.exp_manager.ALGOS["icopro"] is actor and issubclass(actor, ICoPro)
    assert set(ALGOS) >= {"icopro", "pvp", "rlif", "dqfd"}


def _small_icopro(**kwargs) -> ICoPro:
    return ICoPro(
        "MlpPolicy",
        CARTPOLE,
        labeler=build_from_spec(CARTPOLE_LABELER),
        steps_per_iteration=200,
        segment_length=10,
        queries_per_iteration=4,
        propagation_recent_iterations=5,
        n_steps=5,
        buffer_size=5000,
        finetune_max_epochs=20,
        seed=0,
        **kwargs,
    )


def test_load_for_acting_allocates_no_buffers_and_acts_the_same(tmp_path):
    model = _small_icopro()
    model.learn(400)
    model.save(tmp_path / "model.zip")
    actor = load_for_acting(ICoPro, tmp_path / "model.zip", buffer_size=1)
    assert actor.replay_buffer.buffer_size <= 2 and actor.labeled_buffer.capacity == 1
    observations = np.random.default_rng(0).normal(size=(50, 4)).astype(np.float32)
    assert np.array_equal(
        actor.predict(observations, deterministic=True)[0], model.predict(observations, deterministic=True)[0]
    )
    assert len(ICoPro.load(tmp_path / "model.zip").labeled_buffer) == len(model.labeled_buffer) > 0


# --------------------------------------------------------------------------------------------- experiment manager
def _manager(tmp_path: pathlib.Path, env_id: str, algo: str = "icopro", config: str | None = None, **hyperparams):
    return ICoProExperimentManager(
        argparse.Namespace(env=env_id, algo=algo),
        algo,
        env_id,
        str(tmp_path),
        n_timesteps=1000,
        eval_freq=-1,
        hyperparams=hyperparams or None,
        config=config,
        seed=0,
        verbose=0,
    )


def test_default_config_is_zoo_configs(tmp_path):
    assert pathlib.Path(_manager(tmp_path, CARTPOLE).config) == CONFIG_DIR / "icopro.yml"


def test_callback_specs_are_built_and_config_keeps_specs(tmp_path):
    callback = [{"sb3_icopro.labelers.LabelerCallback": {"labeler": CARTPOLE_LABELER}}]
    manager = _manager(tmp_path, CARTPOLE, labeler=None, callback=callback)
    model, _ = manager.setup_experiment()
    (labeler_callback,) = [c for c in manager.callbacks if isinstance(c, LabelerCallback)]
    assert isinstance(labeler_callback.labeler, OracleLabeler) and model.labeler is None
    assert any(isinstance(c, TrueRewardLoggerCallback) for c in manager.callbacks)
    text = (pathlib.Path(manager.params_path) / "config.yml").read_text()
    assert yaml.load(text, Loader=yaml.UnsafeLoader)["callback"] == callback  # the spec, as rl-zoo3 reads it back
    assert "!!python/object:" not in text  # no pickled object


def test_policy_kwargs_can_name_a_features_extractor(tmp_path):
    extractor = {"class": "sb3_icopro.common.torch_layers.SmallAtariCNN", "call": False}
    policy_kwargs = {"features_extractor_class": extractor, "features_extractor_kwargs": {"features_dim": 32}}
    sizes = dict(buffer_size=6000, labeled_buffer_size=100, queries_per_iteration=0)
    manager = _manager(tmp_path, ATARI_FALLBACK_ID, policy_kwargs=policy_kwargs, **sizes)
    model, _ = manager.setup_experiment()
    assert isinstance(model.q_net.features_extractor, SmallAtariCNN) and model.q_net.features_extractor.features_dim == 32
    text = (pathlib.Path(manager.params_path) / "config.yml").read_text()
    assert "!!python/object:" not in text and "!!python/name:" not in text  # the spec, not the class
    assert "sb3_icopro.common.torch_layers.SmallAtariCNN" in text


def test_a_run_that_queries_needs_a_labeler(tmp_path):
    with pytest.raises(ValueError, match="has no labeler"):
        _manager(tmp_path, CARTPOLE, labeler=None).setup_experiment()
    model, _ = _manager(tmp_path, CARTPOLE, labeler=None, queries_per_iteration=0).setup_experiment()
    assert model.labeler is None


def test_evaluation_callback_reports_true_reward(tmp_path):
    manager = _manager(tmp_path, CARTPOLE)
    manager.eval_freq = 100
    manager.setup_experiment()
    (evaluation,) = [c for c in manager.callbacks if type(c) is TrueRewardEvalCallback]
    assert all(evaluation.eval_env.env_is_wrapped(TrueRewardMonitor))


@pytest.mark.parametrize("vec_env", ["dummy", "subproc"])
def test_every_env_is_monitored_on_the_true_return(tmp_path, vec_env):
    """The Monitor files rl-zoo3 writes (what plot_train reads) hold the true return, the proxy beside it."""
    manager = ICoProExperimentManager(
        argparse.Namespace(), "icopro", CARTPOLE, str(tmp_path), eval_freq=-1, vec_env_type=vec_env, seed=0, verbose=0
    )
    manager.setup_experiment()
    env = manager.create_envs(2)
    assert all(env.env_is_wrapped(TrueRewardMonitor))
    env.reset()
    for _ in range(60):
        env.step(np.zeros(2, dtype=np.int64))
    env.close()
    frame = load_results(manager.save_path)
    assert len(frame) > 2 and (frame["r"] == frame["l"]).all() and (frame[PROXY_RETURN_KEY] == 0).all()


# --------------------------------------------------------------------------------- model selection, true reward
class FiveSteps(gym.Env):
    """Episodes of 5 steps; action 0 earns a true reward of 1, action 1 none."""

    observation_space = gym.spaces.Box(0, 1, (1,))
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.t += 1
        return np.zeros(1, dtype=np.float32), float(action == 0), False, self.t >= 5, {}


def anti_proxy_env() -> gym.Env:
    """:class:`FiveSteps` whose proxy is the opposite of its true reward: action 1 earns the proxy."""
    return ProxyRewardWrapper(FiveSteps(), lambda obs, action, true_reward, *_: 1.0 - true_reward)


ANTI_PROXY = "sb3_icopro_tests/AntiProxy-v0"
if ANTI_PROXY not in gym.registry:
    gym.register(ANTI_PROXY, entry_point=anti_proxy_env)


class ActThisWay(BaseCallback):
    """Makes a DQN choose ``actions[i]`` everywhere from call ``steps[i]`` on (zero weights, a biased last layer)."""

    def __init__(self, steps: list[int], actions: list[int]) -> None:
        super().__init__()
        self.plan = dict(zip(steps, actions, strict=True))

    def _on_step(self) -> bool:
        if self.n_calls in self.plan:
            last = self.model.q_net.q_net[-1]
            with th.no_grad():
                last.weight.zero_()
                last.bias.copy_(th.eye(2)[self.plan[self.n_calls]])
        return True


def test_best_model_is_chosen_on_the_true_return(tmp_path):
    """First evaluation: the proxy's favourite (true 0, proxy 5); second: the true reward's (true 5, proxy 0)."""
    config = tmp_path / "dqn.yml"
    entry = {"n_timesteps": 200, "policy": "MlpPolicy", "learning_starts": 10**6, "buffer_size": 1000}
    config.write_text(yaml.dump({ANTI_PROXY: entry}))
    manager = ICoProExperimentManager(
        argparse.Namespace(), "dqn", ANTI_PROXY, str(tmp_path), eval_freq=100, n_eval_episodes=2, config=str(config), seed=0
    )
    manager.log_interval = -1  # the command line's default
    model, _ = manager.setup_experiment()
    manager.callbacks.insert(0, ActThisWay(steps=[100, 200], actions=[1, 0]))  # before the evaluation, same step
    manager.learn(model)
    (evaluation,) = [c for c in manager.callbacks if isinstance(c, TrueRewardEvalCallback)]
    saved = np.load(pathlib.Path(manager.save_path) / "evaluations.npz")
    assert saved["results"].tolist() == [[0.0, 0.0], [5.0, 5.0]]
    assert saved["proxy_results"].tolist() == [[5.0, 5.0], [0.0, 0.0]]
    assert evaluation.best_mean_reward == 5.0
    best = DQN.load(pathlib.Path(manager.save_path) / "best_model.zip")
    assert best.predict(np.zeros(1, dtype=np.float32), deterministic=True)[0] == 0  # SB3's Monitor would pick action 1


# ------------------------------------------------------------------------------------------- hyperparameter search
@pytest.mark.parametrize("algo", sorted(SAMPLERS))
def test_sampled_hyperparameters_build_the_model(algo, tmp_path):
    register_algos()
    assert rl_zoo3.exp_manager.HYPERPARAMS_SAMPLER[algo] is SAMPLERS[algo]
    assert rl_zoo3.exp_manager.HYPERPARAMS_CONVERTER[algo] is convert_corrective_params
    trial = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=1)).ask()
    sampled = SAMPLERS[algo](trial, 2, 1, {})
    # rl-zoo3 turns a stored trial's params into the same arguments (train --trial-id).
    assert convert_corrective_params(trial.params) == sampled
    assert {"steps_per_iteration", "queries_per_iteration", "segment_length", "learning_rate"} <= set(sampled)
    model, _ = _manager(tmp_path, CARTPOLE, algo=algo, config=str(CONFIG_DIR / f"{algo}.yml"), **sampled).setup_experiment()
    for name, value in sampled.items():
        if name == "policy_kwargs":
            sizes = [layer.out_features for layer in model.q_net.q_net if isinstance(layer, th.nn.Linear)]
            assert sizes[:-1] == value["net_arch"] and value["net_arch"] in NET_ARCH.values()
        elif name == "learning_rate":
            assert model.lr_schedule(1.0) == pytest.approx(value)
        else:
            assert getattr(model, name) == value


def _fixed_trial(**params) -> optuna.trial.FixedTrial:
    defaults = {"learning_rate": 1e-4, "net_arch": "small", "margin": 0.5, "label_weight": 0.5}
    defaults |= {"pseudo_label_weight": 0.5, "finetune_learning_rate": 1e-4}
    return optuna.trial.FixedTrial({**defaults, **params})


def test_sampler_fitted_to_the_run_holds_every_label_and_keeps_policy_kwargs():
    config = {"labeled_buffer_size": 1000, "policy_kwargs": {"features_extractor_kwargs": {"features_dim": 32}}}
    sampler = fitted_to_run(SAMPLERS["icopro"], config, n_timesteps=1000)
    sampled = sampler(_fixed_trial(steps_per_iteration=256, segment_length=25, queries_per_iteration=40), 2, 1, {})
    assert sampled["labeled_buffer_size"] == math.ceil(1000 / 256) * 40 * 25  # 4 iterations of 1000 labels
    assert sampled["policy_kwargs"] == {"features_extractor_kwargs": {"features_dim": 32}, "net_arch": [64, 64]}
    small = sampler(_fixed_trial(steps_per_iteration=512, segment_length=5, queries_per_iteration=1), 2, 1, {})
    assert small["labeled_buffer_size"] == 1000  # the config's, when larger
    with_budget = fitted_to_run(SAMPLERS["icopro"], {**config, "max_labels": 30}, n_timesteps=1000)
    budgeted = with_budget(_fixed_trial(steps_per_iteration=256, segment_length=25, queries_per_iteration=40), 2, 1, {})
    assert budgeted["labeled_buffer_size"] == 30 + 1000  # the budget, overshot by at most one batch of 1000 labels


def test_sampler_prunes_iterations_the_envs_cannot_split():
    with pytest.raises(optuna.TrialPruned, match="n_envs=16"):
        SAMPLERS["rlif"](_fixed_trial(steps_per_iteration=256, segment_length=25, queries_per_iteration=4), 2, 16, {})


# ------------------------------------------------------------------------------------------- every config entry
def _entries() -> list[tuple[str, str]]:
    entries = []
    for path in sorted(CONFIG_DIR.glob("*.yml")):
        for key in yaml.safe_load(path.read_text()):
            entries.append((path.stem, key))
    return entries


ENTRIES = _entries()
# dqn.yml and sac.yml configure SB3's own DQN and SAC on the proxy reward (no labels); the other files configure
# corrective algorithms.
PROXY_ONLY_ALGOS = ("dqn", "sac")
CORRECTIVE_ENTRIES = [(algo, key) for algo, key in ENTRIES if algo in ALGOS]
PROXY_ONLY_ENTRIES = [(algo, key) for algo, key in ENTRIES if algo in PROXY_ONLY_ALGOS]
# "atari" is rl-zoo3's entry for Atari ids without their own; Breakout is a game without one.
ATARI_FALLBACK_ID = "BreakoutNoFrameskip-v4"


def _load_entry(algo: str, key: str) -> dict:
    return yaml.safe_load((CONFIG_DIR / f"{algo}.yml").read_text())[key]


def test_every_registered_algorithm_has_a_config():
    assert {algo for algo, _ in ENTRIES} == {*ALGOS, *PROXY_ONLY_ALGOS}
    assert ("icopro", CARTPOLE) in ENTRIES


@pytest.mark.parametrize(("algo", "key"), CORRECTIVE_ENTRIES)
def test_config_buffers_hold_a_whole_run(algo, key):
    entry = _load_entry(algo, key)
    iterations = int(entry["n_timesteps"]) // entry["steps_per_iteration"]
    per_iteration = entry["queries_per_iteration"] * entry["segment_length"]
    assert entry["buffer_size"] >= entry["propagation_recent_iterations"] * entry["steps_per_iteration"]
    # With a label budget, the last iteration's queries can go past it (the budget is checked before each).
    most_labels = iterations * per_iteration
    if entry.get("max_labels") is not None:
        most_labels = min(most_labels, entry["max_labels"] - 1 + per_iteration)
    assert entry["labeled_buffer_size"] >= most_labels


@pytest.mark.parametrize(("algo", "key"), CORRECTIVE_ENTRIES)
def test_config_entry_instantiates_and_steps(algo, key, tmp_path):
    env_id = ATARI_FALLBACK_ID if key == "atari" else key
    atari = rl_zoo3.exp_manager.ExperimentManager.is_atari(env_id)
    # Atari buffers are sized for a real run (tens of GB); everything else is the entry's own.
    overrides = {"buffer_size": 6000, "labeled_buffer_size": 1000} if atari else {}
    config = str(CONFIG_DIR / f"{algo}.yml")
    entry = _load_entry(algo, key)
    if "labeler" not in entry:
        overrides["labeler"] = PLACEHOLDER_LABELER  # these entries take the labeler from the command line
    manager = _manager(tmp_path / "run", env_id, algo=algo, config=config, **overrides)
    model, _ = manager.setup_experiment()
    assert isinstance(model, ALGOS[algo])
    for name in ("steps_per_iteration", "segment_length", "queries_per_iteration", "propagation_recent_iterations"):
        assert getattr(model, name) == entry[name]
    for name in ("correction_share", "segment_alignment"):  # per-task settings, where an entry sets them
        if name in entry:
            assert getattr(model, name) == entry[name]
    if "labeler" in entry:
        assert isinstance(model.labeler, Labeler)
    env = model.get_env()
    obs = env.reset()
    for _ in range(2):
        obs, _, _, infos = env.step(model.predict(obs)[0])
        assert TRUE_REWARD_KEY in infos[0]
    if atari:
        assert env.observation_space.shape == (4, 84, 84)
        assert type(model.replay_buffer) is FrameStackReplayBuffer and model.replay_buffer.n_steps == entry["n_steps"]
        assert env.env_is_wrapped(EpisodicLifeEnv)[0]
        assert not manager.create_envs(1, eval_env=True).env_is_wrapped(EpisodicLifeEnv)[0]
    env.close()


@pytest.mark.parametrize(("algo", "key"), PROXY_ONLY_ENTRIES)
def test_proxy_only_config_entry_instantiates_and_steps(algo, key, tmp_path):
    """The proxy-only baselines' entries build SB3's DQN (SAC) on the same tasks, which report the true reward."""
    env_id = ATARI_FALLBACK_ID if key == "atari" else key
    atari = rl_zoo3.exp_manager.ExperimentManager.is_atari(env_id)
    overrides = {"buffer_size": 6000} if atari else {}
    manager = _manager(tmp_path / "run", env_id, algo=algo, config=str(CONFIG_DIR / f"{algo}.yml"), **overrides)
    model, _ = manager.setup_experiment()
    assert type(model).__name__ == algo.upper() and not hasattr(model, "labeler")
    if atari:
        assert type(model.replay_buffer) is FrameStackReplayBuffer and model.replay_buffer.n_steps == 20
    env = model.get_env()
    obs = env.reset()
    for _ in range(2):
        obs, _, _, infos = env.step(model.predict(obs)[0])
        assert TRUE_REWARD_KEY in infos[0]
    env.close()


def test_training_closes_the_labeler(tmp_path):
    """A labeler holding resources (the web labeler's server) is closed when rl-zoo3's training ends."""

    class ClosingLabeler(OracleLabeler):
        closed = 0

        def close(self) -> None:
            ClosingLabeler.closed += 1

    manager = _manager(tmp_path, CARTPOLE, config=str(CONFIG_DIR / "icopro.yml"), steps_per_iteration=200)
    model, _ = manager.setup_experiment()
    model.labeler = ClosingLabeler(CartPoleExpert())
    manager.n_timesteps, manager.log_interval = 400, -1  # the command line's defaults for these
    manager.learn(model)
    assert ClosingLabeler.closed == 1 and model.iteration == 2


def test_trial_id_0_loads_the_first_trial_of_a_study(tmp_path):
    """rl-zoo3 skips ``--trial-id 0`` (it tests ``self.trial_id``); the package's manager loads it, and ``-params``
    still override the trial."""
    import argparse

    import optuna

    from sb3_icopro.zoo.experiment import ICoProExperimentManager

    storage = f"sqlite:///{tmp_path / 'study.db'}"
    study = optuna.create_study(storage=storage, study_name="s", direction="maximize")
    distributions = {
        "margin": optuna.distributions.FloatDistribution(0.01, 1.0),
        "steps_per_iteration": optuna.distributions.IntDistribution(100, 1000),
    }
    study.add_trial(
        optuna.trial.create_trial(params={"margin": 0.37, "steps_per_iteration": 321}, distributions=distributions, value=1.0)
    )

    def hyperparameters(trial_id, custom=None):
        manager = ICoProExperimentManager(
            argparse.Namespace(),
            "icopro",
            "sb3_icopro/CartPoleZeroProxy-v1",
            str(tmp_path / "logs"),
            storage=storage,
            study_name="s",
            trial_id=trial_id,
            hyperparams=custom,
        )
        return manager.read_hyperparameters()

    hyperparams, saved = hyperparameters(0)
    assert hyperparams["margin"] == saved["margin"] == 0.37 and hyperparams["steps_per_iteration"] == 321
    hyperparams, _ = hyperparameters(0, custom={"margin": 0.5})
    assert hyperparams["margin"] == 0.5 and hyperparams["steps_per_iteration"] == 321
    default, _ = hyperparameters(None)
    assert default.get("margin") != 0.37 and default.get("steps_per_iteration") != 321
