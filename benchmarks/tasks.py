"""The benchmark's tasks, algorithms and labelers, sized for a 2-core CPU.

A task bundles the training env (the agent sees the proxy reward), the scripted expert behind the labelers, and
the hyperparameters every algorithm shares on it, so that algorithms differ only in how they use the labels.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
from stable_baselines3 import DQN
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from sb3_icopro import PVP, RLIF, DQfD, ICoPro
from sb3_icopro.common.policies import DUELING_POLICY_ALIASES
from sb3_icopro.common.query_selection import (
    DisagreementSelector,
    MixtureSelector,
    NoveltySelector,
    QuerySelector,
    TDErrorSelector,
    UncertaintySelector,
)
from sb3_icopro.common.torch_layers import SmallAtariCNN
from sb3_icopro.experts import CartPoleExpert, ScriptedExpert
from sb3_icopro.labelers import Labeler, OracleLabeler

MODES = ("smoke", "quick", "full", "long")


@dataclass(frozen=True)
class Task:
    """One benchmark task.

    :param name: short name used in results
    :param make_env: (seed, training) -> a one-env VecEnv whose reward is the proxy and whose ``info`` carries the
        true reward (``training=False``: the evaluation variant, e.g. Atari episodes are whole games)
    :param make_expert: role -> the scripted expert the labelers are built from (``"labeler"`` judges queried
        steps, ``"policy"`` plays)
    :param policy: SB3 policy name
    :param hyperparams: keyword arguments shared by every algorithm on this task
    :param timesteps: env steps of one run, per mode
    :param eval_every: env steps between evaluations, per mode
    :param eval_episodes: episodes per evaluation, per mode
    :param cost: what one run costs here, for the docs
    :param dqn_hyperparams: keyword arguments for SB3's DQN only (on top of those ``algo_kwargs`` derives)
    :param policy_kwargs: the policy's keyword arguments, for every algorithm (DQN included)
    """

    name: str
    make_env: Callable[[int, bool], VecEnv]
    make_expert: Callable[[str], ScriptedExpert]
    policy: str
    hyperparams: dict[str, Any]
    timesteps: dict[str, int]
    eval_every: dict[str, int]
    eval_episodes: dict[str, int]
    cost: str = ""
    dqn_hyperparams: dict[str, Any] = field(default_factory=dict)
    policy_kwargs: dict[str, Any] = field(default_factory=dict)


def _vectorised(env: gym.Env, seed: int) -> VecEnv:
    venv = DummyVecEnv([lambda: Monitor(env)])
    venv.seed(seed)
    return venv


def _cartpole_env(seed: int, training: bool) -> VecEnv:
    from sb3_icopro.envs.cartpole import make_cartpole_zero_proxy

    return _vectorised(make_cartpole_zero_proxy(), seed)


def _cartpole_expert(role: str) -> ScriptedExpert:
    return CartPoleExpert()


def _highway_env(seed: int, training: bool) -> VecEnv:
    from sb3_icopro.envs.highway import make_highway_env

    return _vectorised(make_highway_env(proxy="lane_change", fast=True), seed)


def _highway_expert(role: str) -> ScriptedExpert:
    from sb3_icopro.envs.highway import labeler_config
    from sb3_icopro.experts.highway import HighwayExpert

    return HighwayExpert.from_config(labeler_config(fast=True))


def _atari_env(env_id: str, seed: int, training: bool) -> VecEnv:
    from sb3_icopro.envs.atari import make_atari_vec_env

    return make_atari_vec_env(env_id, seed=seed, training=training, ram_in_info=True)


def _pong_expert(role: str) -> ScriptedExpert:
    from sb3_icopro.experts.pong import PongExpert

    return PongExpert(role=role)  # type: ignore[arg-type]


def _freeway_expert(role: str) -> ScriptedExpert:
    from sb3_icopro.experts.freeway import FreewayExpert

    return FreewayExpert(role=role)  # type: ignore[arg-type]


TASKS: dict[str, Task] = {
    "cartpole-zero": Task(
        name="cartpole-zero",
        make_env=_cartpole_env,
        make_expert=_cartpole_expert,
        policy="MlpPolicy",
        hyperparams=dict(
            steps_per_iteration=500,
            segment_length=10,
            queries_per_iteration=10,
            propagation_recent_iterations=10,
            n_steps=5,
            buffer_size=20_000,
        ),
        timesteps={"smoke": 1000, "quick": 5000, "full": 10_000, "long": 20_000},
        eval_every={"smoke": 500, "quick": 1000, "full": 1000, "long": 2000},
        eval_episodes={"smoke": 2, "quick": 5, "full": 10, "long": 10},
        cost="CartPole-v1 with a proxy reward of 0: ~10 s per 5k-step run",
    ),
    "highway-fast": Task(
        name="highway-fast",
        make_env=_highway_env,
        make_expert=_highway_expert,
        policy="MlpPolicy",
        hyperparams=dict(
            steps_per_iteration=500,
            segment_length=10,
            queries_per_iteration=10,
            propagation_recent_iterations=100,
            n_steps=20,
            buffer_size=50_000,
            finetune_max_epochs=500,
        ),
        timesteps={"smoke": 500, "quick": 2000, "full": 4000, "long": 12_000},
        eval_every={"smoke": 500, "quick": 1000, "full": 1000, "long": 2000},
        eval_episodes={"smoke": 1, "quick": 5, "full": 10, "long": 10},
        cost="highway-fast-v0 (~40-60 env steps/s here): ~2-4 min per 4k-step run with evaluation",
    ),
    "highway-fast-20k": Task(
        name="highway-fast-20k",
        make_env=_highway_env,
        make_expert=_highway_expert,
        # The reference's highway network: a 128-128 trunk, then 128-unit value and advantage streams.
        policy="DuelingMlpPolicy",
        hyperparams=dict(
            steps_per_iteration=500,
            segment_length=10,
            segment_alignment="end",
            queries_per_iteration=30,
            propagation_recent_iterations=100,
            n_steps=20,
            buffer_size=50_000,
            labeled_buffer_size=2_000,
            finetune_learning_rate=1e-3,
            finetune_max_epochs=1000,
        ),
        timesteps={"smoke": 1000, "quick": 4000, "full": 20_000, "long": 20_000},
        eval_every={"smoke": 500, "quick": 2000, "full": 5000, "long": 5000},
        eval_episodes={"smoke": 2, "quick": 10, "full": 50, "long": 50},
        cost="highway-fast-v0, 20k steps, 50 evaluation episodes every 5k steps: ~10 min per run, two at a time",
    ),
    "pong": Task(
        name="pong",
        make_env=functools.partial(_atari_env, "PongNoFrameskip-v4"),
        make_expert=_pong_expert,
        policy="CnnPolicy",
        hyperparams=dict(
            steps_per_iteration=2000,
            segment_length=25,
            queries_per_iteration=20,
            propagation_recent_iterations=5,
            n_steps=20,
            buffer_size=30_000,
            labeled_buffer_size=20_000,
            finetune_max_epochs=200,
            gradient_steps=100,
        ),
        timesteps={"smoke": 2000, "quick": 6000, "full": 30_000, "long": 100_000},
        eval_every={"smoke": 2000, "quick": 2000, "full": 5000, "long": 10_000},
        eval_episodes={"smoke": 1, "quick": 2, "full": 3, "long": 3},
        cost="PongNoFrameskip-v4, SmallAtariCNN on CPU, two runs sharing the cores: ~5 min per 30k-step run",
        # The 2013 DQN network: half of NatureCNN's time per gradient step on this CPU (docs/results.md).
        policy_kwargs=dict(features_extractor_class=SmallAtariCNN),
    ),
    # Freeway: the proxy (the sign-clipped score) is the score itself, but it is sparse: a crossing takes ~45 UP
    # steps through ten lanes of cars, so an epsilon-greedy agent seldom sees a reward at this scale. Episodes are
    # whole games (2,048 agent steps); one iteration is about one game.
    "freeway": Task(
        name="freeway",
        make_env=functools.partial(_atari_env, "FreewayNoFrameskip-v4"),
        make_expert=_freeway_expert,
        policy="CnnPolicy",
        hyperparams=dict(
            steps_per_iteration=2048,
            segment_length=25,
            queries_per_iteration=20,
            propagation_recent_iterations=5,
            n_steps=20,
            buffer_size=30_000,
            labeled_buffer_size=20_000,
            finetune_max_epochs=200,
            gradient_steps=100,
        ),
        timesteps={"smoke": 2048, "quick": 6144, "full": 30_720, "long": 61_440},
        eval_every={"smoke": 2048, "quick": 2048, "full": 10_240, "long": 10_240},
        eval_episodes={"smoke": 1, "quick": 1, "full": 2, "long": 2},
        cost="FreewayNoFrameskip-v4, SmallAtariCNN on CPU: 35-58 min per ICoPro run, 9-28 min per PVP or DQN run",
        policy_kwargs=dict(features_extractor_class=SmallAtariCNN),
    ),
}


@dataclass(frozen=True)
class Algo:
    """An algorithm of the benchmark: its class and the flags that make it what it is."""

    cls: type
    kwargs: dict[str, Any] = field(default_factory=dict)
    uses_labels: bool = True


# Query selection (docs/icopro.md, "Query selection"): a quarter of each iteration's queries stays uniform, so that
# the scores pick most segments (7 of 10 on CartPole, 22 of 30 on highway-fast-20k) and no part of the state space
# goes unqueried for long when the scores are wrong, as they are early on with an untrained network.
SELECTION_UNIFORM_SHARE = 0.25
SELECTION_VARIANTS: dict[str, QuerySelector] = {
    "uncertainty": UncertaintySelector(),
    "disagreement": DisagreementSelector(),
    "td-error": TDErrorSelector(),
    "novelty": NoveltySelector(),
}

ALGOS: dict[str, Algo] = {
    "icopro": Algo(ICoPro),
    "icopro-no-finetune": Algo(ICoPro, {"use_finetune": False}),
    "icopro-no-pseudo": Algo(ICoPro, {"use_pseudo_labels": False}),
    # Behaviour cloning on the same labels with the margin loss (and the pseudo-label term): no proxy reward.
    "labels-only": Algo(ICoPro, {"use_td": False}),
    # One change each from the task's settings, to test one cause at a time.
    "icopro-start-cut": Algo(ICoPro, {"segment_alignment": "start"}),
    "icopro-ft-lr-1e-4": Algo(ICoPro, {"finetune_learning_rate": 1e-4}),
    "icopro-10-queries": Algo(ICoPro, {"queries_per_iteration": 10}),
    "icopro-60-queries": Algo(ICoPro, {"queries_per_iteration": 60}),
    "icopro-mlp-64": Algo(ICoPro, {"policy": "MlpPolicy"}),
    # Corrections get half the label losses' weight, however many "all good" labels there are.
    "icopro-balanced": Algo(ICoPro, {"correction_share": 0.5}),
    # ICoPro with the task's settings, its queries chosen by a selector's score (and a uniform share): issue 14.
    **{
        f"icopro-{name}": Algo(ICoPro, {"query_selection": MixtureSelector(selector, SELECTION_UNIFORM_SHARE)})
        for name, selector in SELECTION_VARIANTS.items()
    },
    "dqfd": Algo(DQfD),
    "pvp": Algo(PVP),
    "rlif": Algo(RLIF, {"n_steps": 1}),
    "dqn": Algo(DQN, uses_labels=False),
}
# Not trained: the labeler's own policy, evaluated like the others.
LABELER_AS_POLICY = "labeler"
ALGORITHM_NAMES = (*ALGOS, LABELER_AS_POLICY)

ICOPRO_ONLY = {
    "correction_share",
    "use_finetune",
    "use_pseudo_labels",
    "finetune_max_epochs",
    "finetune_target_accuracy",
    "finetune_learning_rate",
}


LABELERS = ("expert", "noisy", "expert-earliest", "expert-3")


def make_labeler(name: str, expert: ScriptedExpert, n_actions: int, seed: int) -> Labeler:
    """The labeler called ``name``, one correction per segment.

    ``expert``: the scripted expert, correcting the state of largest value gap where the expert has values (the
    reference's rule), else the earliest disagreement; ``noisy``: the same, 30% of corrections random;
    ``expert-earliest``: the expert correcting the earliest disagreement (sb3-icopro 0.1's rule for scripted experts);
    ``expert-3``: the expert correcting up to three states per segment (the three largest value gaps).
    """
    if name not in LABELERS:
        raise ValueError(f"Unknown labeler {name!r}: expected one of {LABELERS}")
    oracle = OracleLabeler(
        expert,
        corrections_per_segment=3 if name == "expert-3" else 1,
        correct_by="earliest" if name == "expert-earliest" else "q_diff",
    )
    if name == "noisy":
        from sb3_icopro.labelers import NoisyLabeler

        return NoisyLabeler(oracle, random_action_prob=0.3, n_actions=n_actions, seed=seed)
    return oracle


def policy_of(task: Task, algo: Algo) -> str | type[BasePolicy]:
    """The policy an algorithm runs on a task: the algorithm's own choice, else the task's; dueling aliases are
    resolved to their class, which SB3's own DQN takes too."""
    name = algo.kwargs.get("policy", task.policy)
    return DUELING_POLICY_ALIASES.get(name, name)


def algo_kwargs(task: Task, algo: Algo) -> dict[str, Any]:
    """The constructor arguments of ``algo`` on ``task``."""
    if algo.cls is DQN:
        # DQN on the proxy reward: same network, learning rate, batch and replay as the others, with DQN's own
        # exploration schedule (epsilon 0.001 from the start and no labels would leave it no exploration at all).
        shared = task.hyperparams
        return dict(
            buffer_size=shared.get("buffer_size", 100_000),
            learning_rate=1e-4,
            batch_size=128,
            learning_starts=min(1000, shared["steps_per_iteration"]),
            target_update_interval=shared["steps_per_iteration"],
            train_freq=4,
            gradient_steps=1,
            n_steps=shared.get("n_steps", 1),
            exploration_fraction=0.2,
            policy_kwargs=task.policy_kwargs or None,
            **task.dqn_hyperparams,
        )
    own = {key: value for key, value in algo.kwargs.items() if key != "policy"}
    kwargs = {**task.hyperparams, **own, "policy_kwargs": task.policy_kwargs or None}
    if not issubclass(algo.cls, ICoPro):
        kwargs = {key: value for key, value in kwargs.items() if key not in ICOPRO_ONLY}
    return kwargs
