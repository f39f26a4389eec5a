"""The benchmark's tasks, its headline algorithms and its labelers, sized for a 2-core CPU.

Every setting of a task lives in ``zoo_configs/<algo>.yml``, under the task's own env id (``Task.env_id``, e.g.
``sb3_icopro/BenchmarkCartPoleZero-v1``): the env (``env_kwargs``, ``env_wrapper``, ``eval_env_wrapper``,
``frame_stack``), the policy, the hyperparameters, the labeler and the env steps of the full mode (``n_timesteps``).
So ``python -m sb3_icopro.train`` with that id trains what a cell of the benchmark trains
(``python -m sb3_icopro.benchmark --commands`` prints the command of each run). What stays here is what the command
line has no entry for: the other modes' env steps, the evaluation schedule, the algorithms (small overrides of an
entry; the one-change variants are in :mod:`sb3_icopro.benchmark.variants`) and the labeler variants (small changes
to the entry's labeler).
"""

from __future__ import annotations

import copy
import functools
import inspect
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, cast

import gymnasium as gym
import numpy as np
import yaml
from gymnasium.envs.registration import load_env_creator
from stable_baselines3 import DQN, SAC
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecFrameStack
from stable_baselines3.dqn.policies import DQNPolicy

import sb3_icopro.envs  # noqa: F401  (registers the task ids)
from sb3_icopro import PVP, PVPTD3, RLIF, DQfD, ICoPro, ICoProSAC
from sb3_icopro.benchmark.human_errors import HUMAN_ERROR_LABELERS, human_error_runs_on, human_error_spec
from sb3_icopro.benchmark.paths import ORACLES
from sb3_icopro.common.policies import DUELING_POLICY_ALIASES
from sb3_icopro.configs import CONFIG_DIR
from sb3_icopro.experts import ScriptedExpert
from sb3_icopro.labelers import Labeler
from sb3_icopro.zoo.specs import build_from_spec, import_object

MODES = ("smoke", "quick", "full", "long")
ZOO_CONFIGS = CONFIG_DIR
"""The rl-zoo3 configs, ``<algo>.yml``, which hold the tasks' settings (the repository's ``zoo_configs/``)."""

# Keys of a zoo entry that describe the env or the run, not the model; the labeler and the label budget are the
# matrix's labeler and budget dimensions; rl-zoo3's action noise keys become ``action_noise`` (:func:`action_noise`).
NOT_MODEL_KEYS = frozenset(
    {"n_timesteps", "policy", "env_kwargs", "env_wrapper", "eval_env_wrapper", "frame_stack", "labeler", "max_labels"}
    | {"noise_type", "noise_std"}
)
# rl-zoo3 keys that the benchmark does not reproduce: an entry of a task must not use them.
UNSUPPORTED_KEYS = frozenset({"n_envs", "normalize", "vec_env_wrapper", "monitor_kwargs", "callback"})


@functools.cache
def _zoo_config(config: str) -> dict[str, Any]:
    return yaml.safe_load((ZOO_CONFIGS / f"{config}.yml").read_text())


def zoo_entry(config: str, env_id: str) -> dict[str, Any]:
    """A copy of the entry of ``env_id`` in ``zoo_configs/<config>.yml``, as rl-zoo3 reads it (specs not built).

    :raises KeyError: naming the file, when it has no entry for ``env_id``
    """
    entries = _zoo_config(config)
    if env_id not in entries:
        raise KeyError(f"zoo_configs/{config}.yml has no entry for {env_id!r}: add one (see the benchmark entries there)")
    entry = copy.deepcopy(entries[env_id])
    unsupported = UNSUPPORTED_KEYS & set(entry)
    if unsupported:
        raise ValueError(f"The benchmark does not reproduce {sorted(unsupported)} of zoo_configs/{config}.yml:{env_id}")
    return entry


def wrap(env: gym.Env, wrappers: str | dict[str, Any] | list[str | dict[str, Any]]) -> gym.Env:
    """``env`` in the wrappers of an rl-zoo3 ``env_wrapper`` value (a dotted class path, or ``{path: kwargs}``, or a
    list of them, innermost first), as rl-zoo3's ``get_wrapper_class`` wraps it. Not rl-zoo3's own function: importing
    rl-zoo3 replaces gymnasium's TimeLimit by its own (the same episodes for SB3), which the benchmark never had."""
    for wrapper in wrappers if isinstance(wrappers, list) else [wrappers]:
        name, kwargs = next(iter(wrapper.items())) if isinstance(wrapper, dict) else (wrapper, {})
        env = import_object(name)(env, **(kwargs or {}))
    return env


@dataclass(frozen=True)
class Task:
    """One benchmark task: its settings are the zoo entries of ``env_id``; this adds the harness's own.

    :param name: short name used in results
    :param env_id: the registered id whose ``zoo_configs/<algo>.yml`` entries hold the task's settings
    :param timesteps_other_modes: env steps of one run in the modes other than ``full``, whose steps are the
        entries' ``n_timesteps`` (:attr:`timesteps` has them all)
    :param eval_every: env steps between evaluations, per mode
    :param eval_episodes: episodes per evaluation, per mode
    :param cost: what one run costs here, for the docs
    :param continuous: whether its actions are a Box (for ICoProSAC and the other continuous algorithms), not
        discrete; an algorithm runs only on tasks of its own kind (:meth:`Algo.runs_on`)
    :param config: the zoo config whose entry holds the env, the labeler and the full mode's env steps (``icopro``;
        ``icopro_sac`` for continuous tasks)
    """

    name: str
    env_id: str
    timesteps_other_modes: dict[str, int]
    eval_every: dict[str, int]
    eval_episodes: dict[str, int]
    cost: str = ""
    continuous: bool = False
    config: str = "icopro"

    def entry(self, config: str | None = None) -> dict[str, Any]:
        """The task's entry in ``zoo_configs/<config>.yml`` (a copy, specs not built); by default :attr:`config`'s."""
        return zoo_entry(config or self.config, self.env_id)

    @property
    def timesteps(self) -> dict[str, int]:
        """Env steps of one run, per mode."""
        return {**self.timesteps_other_modes, "full": int(float(self.entry()["n_timesteps"]))}

    def make_env(self, seed: int, training: bool) -> VecEnv:
        """A one-env VecEnv whose reward is the proxy and whose ``info`` carries the true reward, as rl-zoo3 builds it
        from the entry: the id's env with the entry's ``env_kwargs``, then its ``env_wrapper`` (for evaluation,
        ``training=False``, its ``eval_env_wrapper``) and ``frame_stack``.

        The env is the registered factory's own, as the benchmark has always built it: ``gym.make`` would wrap it in
        gymnasium's env checker and order enforcing as well, which change nothing it does.
        """
        entry = self.entry()
        spec = gym.spec(self.env_id)
        creator = cast("Callable[..., gym.Env]", load_env_creator(cast(str, spec.entry_point)))
        factory = functools.partial(creator, **{**spec.kwargs, **entry.get("env_kwargs", {})})
        wrappers = entry.get("env_wrapper") if training else entry.get("eval_env_wrapper", entry.get("env_wrapper"))
        if wrappers is None:
            # How the benchmark has always built CartPole and highway: a Monitor in a seeded DummyVecEnv (and Atari
            # with SB3's make_vec_env, which also seeds the action space, as the model does again). Kept as it was,
            # so that the runs of docs/results.md are rebuilt exactly.
            env = factory()
            venv: VecEnv = DummyVecEnv([lambda: Monitor(env)])
            venv.seed(seed)
            return venv
        venv = make_vec_env(factory, seed=seed, wrapper_class=functools.partial(wrap, wrappers=wrappers))
        frame_stack = entry.get("frame_stack", 1)
        return VecFrameStack(venv, frame_stack) if frame_stack > 1 else venv

    def make_expert(self, role: str = "labeler", **settings: Any) -> ScriptedExpert:
        """The scripted expert of the task's labeler (the ``model`` of the icopro entry's ``labeler``), in ``role``
        where it takes one: ``"labeler"`` judges queried steps, ``"policy"`` plays; ``settings`` override the
        keyword arguments of its spec (e.g. a controller's gains, for a probe)."""
        spec = self.entry()["labeler"]["kwargs"]["model"]
        if "role" in inspect.signature(import_object(spec["class"])).parameters:
            spec.setdefault("kwargs", {})["role"] = role
        spec.setdefault("kwargs", {}).update(settings)
        return build_from_spec(spec)


TASKS: dict[str, Task] = {
    "cartpole-zero": Task(
        name="cartpole-zero",
        env_id="sb3_icopro/BenchmarkCartPoleZero-v1",
        timesteps_other_modes={"smoke": 1000, "quick": 5000, "long": 20_000},
        eval_every={"smoke": 500, "quick": 1000, "full": 1000, "long": 2000},
        eval_episodes={"smoke": 2, "quick": 5, "full": 10, "long": 10},
        cost="CartPole-v1 with a proxy reward of 0: ~10 s per 5k-step run",
    ),
    "highway-fast": Task(
        name="highway-fast",
        env_id="sb3_icopro/BenchmarkHighwayFast-v0",
        timesteps_other_modes={"smoke": 500, "quick": 2000, "long": 12_000},
        eval_every={"smoke": 500, "quick": 1000, "full": 1000, "long": 2000},
        eval_episodes={"smoke": 1, "quick": 5, "full": 10, "long": 10},
        cost="highway-fast-v0 (~40-60 env steps/s here): ~2-4 min per 4k-step run with evaluation",
    ),
    "highway-fast-20k": Task(
        name="highway-fast-20k",
        env_id="sb3_icopro/BenchmarkHighwayFast20k-v0",
        timesteps_other_modes={"smoke": 1000, "quick": 4000, "long": 20_000},
        eval_every={"smoke": 500, "quick": 2000, "full": 5000, "long": 5000},
        eval_episodes={"smoke": 2, "quick": 10, "full": 50, "long": 50},
        cost="highway-fast-v0, 20k steps, 50 evaluation episodes every 5k steps: ~10 min per run, two at a time",
    ),
    "pong": Task(
        name="pong",
        env_id="sb3_icopro/BenchmarkPong-v4",
        timesteps_other_modes={"smoke": 2000, "quick": 6000, "long": 100_000},
        eval_every={"smoke": 2000, "quick": 2000, "full": 5000, "long": 10_000},
        eval_episodes={"smoke": 1, "quick": 2, "full": 3, "long": 3},
        cost="PongNoFrameskip-v4, SmallAtariCNN on CPU, two runs sharing the cores: ~5 min per 30k-step run",
    ),
    # Freeway: the proxy (the sign-clipped score) is sparse. Episodes are whole games (2,048 agent steps); one
    # iteration is about one game.
    "freeway": Task(
        name="freeway",
        env_id="sb3_icopro/BenchmarkFreeway-v4",
        timesteps_other_modes={"smoke": 2048, "quick": 6144, "long": 61_440},
        eval_every={"smoke": 2048, "quick": 2048, "full": 10_240, "long": 10_240},
        eval_episodes={"smoke": 1, "quick": 1, "full": 2, "long": 2},
        cost="FreewayNoFrameskip-v4, SmallAtariCNN on CPU: 35-58 min per ICoPro run, 9-28 min per PVP or DQN run",
    ),
    # Continuous actions: ICoProSAC and its baselines, each task with a proxy that misleads. The smoke mode's 400
    # steps are SAC's; ICoPro's runs make their first whole iteration (1,000 steps) and stop.
    "pendulum-spin": Task(
        name="pendulum-spin",
        env_id="sb3_icopro/BenchmarkPendulumSpin-v1",
        timesteps_other_modes={"smoke": 400, "quick": 4000, "long": 20_000},
        eval_every={"smoke": 200, "quick": 1000, "full": 1000, "long": 2000},
        eval_episodes={"smoke": 1, "quick": 5, "full": 10, "long": 10},
        cost="Pendulum-v1 with the spin proxy, SAC's 256-256 MLP: ~4 min per 10k-step run",
        continuous=True,
        config="icopro_sac",
    ),
    "highway-continuous": Task(
        name="highway-continuous",
        env_id="sb3_icopro/BenchmarkHighwayContinuous-v0",
        timesteps_other_modes={"smoke": 400, "quick": 4000, "long": 20_000},
        eval_every={"smoke": 200, "quick": 2000, "full": 2000, "long": 5000},
        eval_episodes={"smoke": 1, "quick": 5, "full": 5, "long": 10},
        cost="highway-fast-v0 with (throttle, steering) and the lane-change proxy: ~6-7 min per 10k-step run",
        continuous=True,
        config="icopro_sac",
    ),
}
CONTINUOUS_TASKS = tuple(name for name, task in TASKS.items() if task.continuous)


@dataclass(frozen=True)
class Algo:
    """An algorithm of the benchmark: its class, the zoo config it reads (``zoo_configs/<config>.yml``) and the
    overrides of that config's entry that make it what it is (``policy`` among them replaces the entry's); a variant
    that only some tasks' observations fit names them in ``only_tasks``. ``continuous`` algorithms (Box actions)
    run on the continuous tasks only, the others on the discrete ones only."""

    cls: type
    config: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    uses_labels: bool = True
    only_tasks: tuple[str, ...] = ()
    continuous: bool = False

    def runs_on(self, task: str) -> bool:
        """Whether the matrix runs this algorithm on ``task``: one of its kind of actions (:attr:`Task.continuous`),
        and one of :attr:`only_tasks` where that names some."""
        return TASKS[task].continuous == self.continuous and (not self.only_tasks or task in self.only_tasks)


# The headline algorithms: ICoPro, its ablations and its baselines (the one-change variants are in variants.py).
ALGOS: dict[str, Algo] = {
    "icopro": Algo(ICoPro, "icopro"),
    "icopro-no-finetune": Algo(ICoPro, "icopro", {"use_finetune": False}),
    "icopro-no-pseudo": Algo(ICoPro, "icopro", {"use_pseudo_labels": False}),
    # Behaviour cloning on the same labels with the margin loss (and the pseudo-label term): no proxy reward.
    "labels-only": Algo(ICoPro, "icopro", {"use_td": False}),
    "dqfd": Algo(DQfD, "dqfd"),
    "pvp": Algo(PVP, "pvp"),
    "rlif": Algo(RLIF, "rlif"),
    # DQN on the proxy reward: same network, learning rate, batch and replay as the others, with DQN's own
    # exploration schedule (epsilon 0.001 from the start and no labels would leave it no exploration at all).
    "dqn": Algo(DQN, "dqn", uses_labels=False),
    # Continuous actions, on the continuous tasks only: ICoProSAC, its labels-only variant (the margin and
    # pseudo-label losses without SAC's), PVP on TD3, and SB3's SAC on the proxy reward (no labels).
    "icopro-sac": Algo(ICoProSAC, "icopro_sac", continuous=True),
    "labels-only-sac": Algo(ICoProSAC, "icopro_sac", {"use_td": False}, continuous=True),
    "pvp-td3": Algo(PVPTD3, "pvp_td3", continuous=True),
    "sac": Algo(SAC, "sac", uses_labels=False, continuous=True),
}
# Not trained: the labeler's own policy, evaluated like the others.
LABELER_AS_POLICY = "labeler"


LABELERS = ("expert", "noisy", "expert-earliest", "expert-3", "expert-all", "oracle", *HUMAN_ERROR_LABELERS)
# The trained oracles of the ``oracle`` labeler, by task: SB3 models trained on the task's env with the true reward as
# the reward. Committed, so that the runs that use them are reproducible.
ORACLE_CHECKPOINTS = {
    "highway-fast-20k": ORACLES / "highway_fast_20k_dqn.zip",
    "highway-continuous": ORACLES / "highway_continuous_sac.zip",
}
# How each oracle labels (``OracleLabeler.from_checkpoint``'s arguments besides the path): a DQN corrects one state a
# segment, where its Q-values differ most (the reference's rule); a SAC, as the task's scripted expert does, every
# state where its action is farther than the expert's tolerance from the agent's.
ORACLE_SETTINGS: dict[str, dict[str, Any]] = {
    "highway-fast-20k": {"algo": "dqn", "corrections_per_segment": 1},
    "highway-continuous": {"algo": "sac", "corrections_per_segment": None, "tolerance": [0.3, 0.1]},
}


def labeler_runs_on(name: str, task: str) -> bool:
    """Whether the labeler called ``name`` exists on ``task``: the ``oracle`` only where one was trained, a
    human-error labeler only on its imperfection's tasks (:data:`~sb3_icopro.benchmark.human_errors.IMPERFECTIONS`)."""
    if name in HUMAN_ERROR_LABELERS:
        return human_error_runs_on(name, task)
    return name != "oracle" or task in ORACLE_CHECKPOINTS


def labeler_has_policy(name: str) -> bool:
    """Whether the labeler called ``name`` has a policy of its own to evaluate (:data:`LABELER_AS_POLICY`): not the
    human-error labelers, whose errors are in how they answer queries, not in how they would act."""
    return name not in HUMAN_ERROR_LABELERS


def labeler_spec(task: Task, algo: Algo, name: str, action_space: gym.spaces.Space, seed: int) -> dict[str, Any]:
    """The spec (:mod:`sb3_icopro.zoo.specs`) of the labeler called ``name``, from the labeler of the algorithm's
    entry (the task's scripted expert, one correction per segment), for a task whose actions are ``action_space``
    (Discrete or Box).

    ``expert``: the entry's labeler: the scripted expert, correcting the state of largest value gap where the expert
    has values (the reference's rule), else the earliest disagreement; ``noisy``: the same, 30% of corrections
    random (uniform over the actions, or in the Box); ``expert-earliest``: the expert correcting the earliest
    disagreement; ``expert-3``: the expert correcting up to three states
    per segment (the three largest value gaps); ``expert-all``: the expert correcting every state of a segment where
    it disagrees; ``oracle``: a model trained on the true reward (:data:`ORACLE_CHECKPOINTS`, on the tasks that have
    one) instead of the scripted expert, labelling as :data:`ORACLE_SETTINGS` says (a DQN: one correction per
    segment where its Q-values differ most, the reference's labeler); ``<imperfection>-<level>`` (``late-2``,
    ``boltzmann-0.1``, ...): ``expert`` erring as people do, on the tasks of its imperfection
    (:mod:`sb3_icopro.benchmark.human_errors`).
    """
    if name not in LABELERS:
        raise ValueError(f"Unknown labeler {name!r}: expected one of {LABELERS}")
    if name in HUMAN_ERROR_LABELERS:
        return human_error_spec(name, task.name, task.entry(algo.config)["labeler"], action_space, seed)
    if not labeler_runs_on(name, task.name):
        raise ValueError(f"No {name!r} labeler on task {task.name!r}: oracles are trained for {sorted(ORACLE_CHECKPOINTS)}")
    if name == "oracle":
        kwargs = {"path": str(ORACLE_CHECKPOINTS[task.name]), **ORACLE_SETTINGS[task.name]}
        return {"class": "sb3_icopro.labelers.OracleLabeler", "method": "from_checkpoint", "kwargs": kwargs}
    spec = task.entry(algo.config)["labeler"]
    if name == "expert-3":
        spec["kwargs"]["corrections_per_segment"] = 3
    if name == "expert-all":
        spec["kwargs"]["corrections_per_segment"] = None
    if name == "expert-earliest":
        spec["kwargs"]["correct_by"] = "earliest"
    if name == "noisy":
        noise: dict[str, Any] = {"random_action_prob": 0.3}
        if isinstance(action_space, gym.spaces.Box):
            noise.update(seed=seed, action_space=box_spec(action_space))
        else:
            noise.update(n_actions=int(cast(gym.spaces.Discrete, action_space).n), seed=seed)
        return {"class": "sb3_icopro.labelers.NoisyLabeler", "kwargs": {"base": spec, **noise}}
    return spec


def box_spec(space: gym.spaces.Box) -> dict[str, Any]:
    """A spec of ``space`` that :func:`~sb3_icopro.zoo.specs.build_from_spec` builds back (bounds as lists, one
    value each where the bounds are uniform, as YAML would write them)."""
    low, high = (bound.item(0) if np.all(bound == bound.flat[0]) else bound.tolist() for bound in (space.low, space.high))
    return {"class": "gymnasium.spaces.Box", "kwargs": {"low": low, "high": high, "shape": list(space.shape)}}


def make_labeler(task: Task, algo: Algo, name: str, action_space: gym.spaces.Space, seed: int) -> Labeler:
    """The labeler called ``name`` (see :func:`labeler_spec`)."""
    return build_from_spec(labeler_spec(task, algo, name, action_space, seed))


def action_noise(task: Task, algo: Algo, action_space: gym.spaces.Space) -> dict[str, Any]:
    """``{"action_noise": ...}`` as rl-zoo3 builds it from the entry's ``noise_type`` and ``noise_std`` (zero-mean
    Gaussian noise of that std in every action dimension); ``{}`` for an entry without them."""
    entry = task.entry(algo.config)
    if entry.get("noise_type") is None:
        return {}
    if entry["noise_type"].strip() != "normal" or not isinstance(action_space, gym.spaces.Box):
        raise ValueError(f"zoo_configs/{algo.config}.yml:{task.env_id}: the benchmark builds normal noise on Box actions")
    n = action_space.shape[0]
    return {"action_noise": NormalActionNoise(mean=np.zeros(n), sigma=entry["noise_std"] * np.ones(n))}


def policy_of(task: Task, algo: Algo) -> str | type[DQNPolicy]:
    """The policy an algorithm runs on a task: the algorithm's own choice, else its entry's; a dotted path is
    imported (as rl-zoo3 does) and dueling aliases are resolved to their class, which SB3's own DQN takes too."""
    name = algo.kwargs.get("policy", task.entry(algo.config)["policy"])
    policy = import_object(name) if "." in name else DUELING_POLICY_ALIASES.get(name, name)
    return cast("str | type[DQNPolicy]", policy)


def algo_kwargs(task: Task, algo: Algo) -> dict[str, Any]:
    """The constructor arguments of ``algo`` on ``task`` but the labeler and the label budget: its entry's, specs
    built, with the algorithm's overrides."""
    entry = task.entry(algo.config)
    kwargs = {key: build_from_spec(value) for key, value in entry.items() if key not in NOT_MODEL_KEYS}
    kwargs.update({key: build_from_spec(value) for key, value in algo.kwargs.items() if key != "policy"})
    return kwargs
