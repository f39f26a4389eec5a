"""Every row of docs/icopro.md's "Can I use?" is a tested case: each algorithm of the package runs an iteration on
each observation space it lists, with the diagnostics on, alone and vectorised, and refuses the action spaces it
does not support with a message that names them."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from conftest import ScriptedLabeler
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env

from sb3_icopro import PVP, PVPTD3, RLIF, DQfD, ICoPro, ICoProSAC
from sb3_icopro.labelers import Correction

OBSERVATION_SPACES: dict[str, spaces.Space] = {
    "Box": spaces.Box(-1.0, 1.0, (3,), np.float32),
    "Discrete": spaces.Discrete(16),
    "MultiDiscrete": spaces.MultiDiscrete([3, 4]),
    "MultiBinary": spaces.MultiBinary(5),
    "Dict": spaces.Dict({"position": spaces.Box(-1.0, 1.0, (2,), np.float32), "cell": spaces.Discrete(4)}),
}
DISCRETE_ALGORITHMS = [ICoPro, PVP, RLIF, DQfD]
BOX_ALGORITHMS = [ICoProSAC, PVPTD3]


class SpacesEnv(gym.Env):
    """Random observations of any space, episodes of 7 steps (shorter than nothing: segments of 5 fit), reward 0."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        self.observation_space = observation_space
        self.action_space = action_space
        self.steps = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        self.observation_space.seed(seed)
        self.steps = 0
        return self.observation_space.sample(), {}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        self.steps += 1
        return self.observation_space.sample(), 0.0, False, self.steps >= 7, {}


def first_step_labeler(action: Any) -> ScriptedLabeler:
    return ScriptedLabeler(lambda query: Correction({0: action}))


def settings(algorithm: type, observation: str) -> dict[str, Any]:
    kwargs: dict[str, Any] = dict(
        steps_per_iteration=40,
        segment_length=5,
        queries_per_iteration=2,
        batch_size=8,
        buffer_size=200,
        learning_starts=0,
        log_diagnostics=True,
        seed=0,
        policy_kwargs={"net_arch": [16]},
    )
    if algorithm in (ICoPro, ICoProSAC):
        kwargs["finetune_max_epochs"] = 2
    if algorithm in DISCRETE_ALGORITHMS:
        # SB3 has no n-step buffer for Dict observations; RLIF is 1-step by design.
        kwargs["n_steps"] = 1 if observation == "Dict" or algorithm is RLIF else 3
    return kwargs


def policy_for(observation: str) -> str:
    return "MultiInputPolicy" if observation == "Dict" else "MlpPolicy"


@pytest.mark.parametrize("n_envs", [1, 2])
@pytest.mark.parametrize("observation", sorted(OBSERVATION_SPACES))
@pytest.mark.parametrize("algorithm", DISCRETE_ALGORITHMS, ids=lambda cls: cls.__name__)
def test_discrete_actions_on_every_observation_space(algorithm, observation, n_envs):
    space = OBSERVATION_SPACES[observation]
    env = make_vec_env(lambda: SpacesEnv(space, spaces.Discrete(3)), n_envs=n_envs, seed=0)
    labeler = first_step_labeler(2)
    model = algorithm(policy_for(observation), env, labeler=labeler, **settings(algorithm, observation))
    model.learn(80)
    assert model.iteration == 2 and len(labeler.seen) == 4
    assert len(model.labeled_buffer) >= model.labeled_buffer.n_corrections >= 1
    action, _ = model.predict(env.observation_space.sample(), deterministic=True)
    assert env.action_space.contains(int(np.asarray(action).item()))


@pytest.mark.parametrize("observation", ["Box", "Dict"])
@pytest.mark.parametrize("algorithm", BOX_ALGORITHMS, ids=lambda cls: cls.__name__)
def test_box_actions_on_the_observation_spaces_it_lists(algorithm, observation):
    space = OBSERVATION_SPACES[observation]
    env = make_vec_env(lambda: SpacesEnv(space, spaces.Box(-1.0, 1.0, (2,), np.float32)), n_envs=2, seed=0)
    labeler = first_step_labeler(np.array([0.5, -0.5], np.float32))
    model = algorithm(policy_for(observation), env, labeler=labeler, **settings(algorithm, observation))
    model.learn(80)
    assert model.iteration == 2 and len(model.labeled_buffer) >= model.labeled_buffer.n_corrections >= 1


@pytest.mark.parametrize(
    "action_space",
    [spaces.Box(-1.0, 1.0, (2,), np.float32), spaces.MultiDiscrete([2, 2]), spaces.MultiBinary(2)],
    ids=lambda space: type(space).__name__,
)
@pytest.mark.parametrize("algorithm", DISCRETE_ALGORITHMS, ids=lambda cls: cls.__name__)
def test_the_dqn_family_refuses_other_action_spaces_by_name(algorithm, action_space):
    env = SpacesEnv(OBSERVATION_SPACES["Box"], action_space)
    with pytest.raises(AssertionError, match=type(action_space).__name__):
        algorithm("MlpPolicy", env, labeler=first_step_labeler(0), **settings(algorithm, "Box"))
