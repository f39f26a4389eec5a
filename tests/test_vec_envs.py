"""Every VecEnv SB3 ships, under ICoPro and its baselines: Dummy and Subproc, with VecFrameStack, VecNormalize and
VecTransposeImage. A SubprocVecEnv's worker dies on any error while answering (a missing attribute, a value it
cannot pickle), so what the queries gather there (action names, frames) must never ask for such a thing."""

from __future__ import annotations

import pathlib
import threading
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import TINY_ICOPRO, FrameEnv
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import (
    DummyVecEnv,
    SubprocVecEnv,
    VecEnv,
    VecFrameStack,
    VecNormalize,
    VecTransposeImage,
)

from sb3_icopro import PVP, RLIF, DQfD, ICoPro, OracleLabeler
from sb3_icopro.envs.cartpole import make_cartpole_zero_proxy
from sb3_icopro.experts import CartPoleExpert
from sb3_icopro.labelers import Correction, Labeler, Query
from sb3_icopro.labelers.store import LabelStore, load_labels

IMAGE_ACTION_NAMES = ["stay", "up", "down"]


class RenderedFrameEnv(FrameEnv):
    """A tiny image env that renders RGB frames and, once it has, holds something that cannot be pickled (as
    CartPole's and highway-env's pygame surfaces): asking a worker for the env itself would kill it."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, episodes: Sequence[tuple[int, bool]]) -> None:
        super().__init__((36, 36, 1), episodes)
        self.render_mode = "rgb_array"
        self.screen: threading.Lock | None = None

    def render(self) -> np.ndarray:
        self.screen = threading.Lock()
        return np.full((6, 8, 3), self.t, np.uint8)


class NamedFrameEnv(RenderedFrameEnv):
    """... that names its actions as Atari envs do."""

    def get_action_meanings(self) -> list[str]:
        return list(IMAGE_ACTION_NAMES)


class FrameGrabber(Labeler):
    """Looks at the frames as a person would; corrects the first step of each segment to another action."""

    needs_frames = True

    def __init__(self) -> None:
        self.queries: list[Query] = []

    def label(self, queries: Sequence[Query]) -> list[Correction]:
        self.queries.extend(queries)
        return [Correction({0: (int(query.actions[0]) + 1) % int(query.n_actions or 2)}) for query in queries]


class FrameOracle(OracleLabeler):
    """The CartPole expert, asked with frames (as the web labeler is)."""

    needs_frames = True


def image_envs(vec_env_cls: type[VecEnv], names: bool = True) -> VecEnv:
    episodes = [((23, False), (17, True)), ((31, True), (12, False))]
    env_class = NamedFrameEnv if names else RenderedFrameEnv
    return vec_env_cls([lambda i=i: env_class(episodes[i]) for i in range(2)])  # type: ignore[call-arg]


def cartpole_envs(vec_env_cls: type[VecEnv]) -> VecEnv:
    return make_vec_env(make_cartpole_zero_proxy, n_envs=2, vec_env_cls=vec_env_cls, env_kwargs={"render_mode": "rgb_array"})


# name -> (the env over a base VecEnv class, policy, the action names queries carry with Dummy / with Subproc)
STACKS: dict[str, tuple[Callable[[type[VecEnv]], VecEnv], str, tuple[list[str] | None, list[str] | None]]] = {
    "cartpole": (cartpole_envs, "MlpPolicy", (["push left", "push right"], None)),
    "cartpole-normalize": (lambda cls: VecNormalize(cartpole_envs(cls)), "MlpPolicy", (["push left", "push right"], None)),
    "cartpole-stack-normalize": (
        lambda cls: VecNormalize(VecFrameStack(cartpole_envs(cls), 2)),
        "MlpPolicy",
        (["push left", "push right"], None),
    ),
    "images-unnamed": (lambda cls: image_envs(cls, names=False), "CnnPolicy", (None, None)),
    "images-transpose": (lambda cls: VecTransposeImage(image_envs(cls)), "CnnPolicy", (IMAGE_ACTION_NAMES,) * 2),
    "images-stack": (lambda cls: VecFrameStack(image_envs(cls), 4), "CnnPolicy", (IMAGE_ACTION_NAMES,) * 2),
    "images-stack-transpose": (
        lambda cls: VecTransposeImage(VecFrameStack(image_envs(cls), 4)),
        "CnnPolicy",
        (IMAGE_ACTION_NAMES,) * 2,
    ),
}


def assert_workers_alive(env: VecEnv) -> None:
    env.reset()
    env.step(np.zeros(env.num_envs, dtype=np.int64))
    base = env.unwrapped
    if isinstance(base, SubprocVecEnv):
        assert all(process.is_alive() for process in base.processes)


@pytest.mark.parametrize("vec_env_cls", [DummyVecEnv, SubprocVecEnv], ids=["dummy", "subproc"])
@pytest.mark.parametrize("stack", list(STACKS))
def test_queries_gather_frames_and_names_through_every_wrapper(stack: str, vec_env_cls: type[VecEnv]) -> None:
    make_env, policy, names = STACKS[stack]
    env = make_env(vec_env_cls)
    labeler = FrameGrabber()
    try:
        model = ICoPro(policy, env, labeler=labeler, finetune_max_epochs=3, seed=0, **TINY_ICOPRO)
        model.learn(120)
        assert model.iteration == 2 and len(model.labeled_buffer) == 4
        expected_names = names[vec_env_cls is SubprocVecEnv]
        for query in labeler.queries:
            assert query.frames is not None and len(query.frames) == len(query)
            assert all(frame.ndim == 3 and frame.shape[-1] == 3 for frame in query.frames)
            assert (None if query.action_names is None else list(query.action_names)) == expected_names
            # What the env gave, before any VecNormalize: the replay buffer's raw column.
            stored = model.replay_buffer.observations[query.buffer_positions, query.env_index]
            np.testing.assert_array_equal(query.observations, stored)
        assert_workers_alive(env)
    finally:
        env.close()


def trained_on_cartpole(vec_env_cls: type[VecEnv], algo: type[ICoPro] | type[PVP] | type[RLIF] | type[DQfD]) -> Any:
    env = cartpole_envs(vec_env_cls)  # sb3_icopro/CartPoleZeroProxy-v1's factory
    own = {"finetune_max_epochs": 20} if issubclass(algo, ICoPro) else {}
    model = algo(
        "MlpPolicy",
        env,
        labeler=FrameOracle(CartPoleExpert()),
        steps_per_iteration=100,
        queries_per_iteration=4,
        propagation_recent_iterations=4,
        n_steps=1,
        buffer_size=1000,
        seed=0,
        **own,
    )
    model.learn(400)
    assert_workers_alive(env)
    env.close()
    return model


@pytest.mark.slow
@pytest.mark.parametrize("algo", [ICoPro, PVP, RLIF, DQfD])
def test_subprocess_cartpole_trains_as_in_this_process(algo: type[ICoPro]) -> None:
    """The zero-proxy CartPole in two worker processes, a few hundred steps with the expert asked with frames: the
    same labels and the same network as with DummyVecEnv."""
    subprocess, dummy = trained_on_cartpole(SubprocVecEnv, algo), trained_on_cartpole(DummyVecEnv, algo)
    assert subprocess.iteration == 4 and len(subprocess.labeled_buffer) > 0
    n = len(dummy.labeled_buffer)
    assert len(subprocess.labeled_buffer) == n
    np.testing.assert_array_equal(subprocess.labeled_buffer.observations[:n], dummy.labeled_buffer.observations[:n])
    np.testing.assert_array_equal(subprocess.labeled_buffer.actions[:n], dummy.labeled_buffer.actions[:n])
    for name, tensor in dummy.policy.state_dict().items():
        assert th.equal(tensor, subprocess.policy.state_dict()[name]), name


def test_highway_action_names_come_from_its_config_in_a_worker() -> None:
    """A highway env that has rendered holds pygame surfaces: its names are read from its config, not from it."""
    highway = pytest.importorskip("sb3_icopro.envs.highway")
    from sb3_icopro.common.recorder import action_names_of

    env = SubprocVecEnv([lambda: highway.make_highway_env(fast=True, render_mode="rgb_array")] * 2)
    try:
        env.reset()
        assert all(image is not None for image in env.get_images())
        assert action_names_of(env) == ["LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER"]
        assert_workers_alive(env)
    finally:
        env.close()


# VecNormalize: labelers see raw observations, the network normalised ones ------------------------------------------
class StateInInfo(gym.Wrapper):
    """Puts the observation each action was taken in, as the env gave it, into that step's info."""

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self.state = obs
        return obs, info

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["state"], self.state = self.state, obs
        return obs, reward, terminated, truncated, info


class RecordingOracle(OracleLabeler):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.queries: list[Query] = []

    def label(self, queries: Sequence[Query]) -> list[Correction]:
        self.queries.extend(queries)
        return super().label(queries)


def test_labelers_see_raw_observations_under_vec_normalize_and_the_network_normalised_ones(tmp_path: pathlib.Path) -> None:
    env = VecNormalize(DummyVecEnv([lambda: StateInInfo(make_cartpole_zero_proxy())] * 2))
    expert = CartPoleExpert()
    labeler = RecordingOracle(expert)
    store = LabelStore(tmp_path / "labels.sqlite", run_id="normalised")
    small = {**TINY_ICOPRO, "steps_per_iteration": 200, "queries_per_iteration": 4, "buffer_size": 1000}
    model = ICoPro("MlpPolicy", env, labeler=labeler, label_store=store, finetune_max_epochs=20, seed=0, **small)
    model.learn(600)

    # The expert is asked about the very states the env produced: it chooses as it would have in the env.
    raw_of = {query.key: np.stack([info["state"] for info in query.infos]) for query in labeler.queries}
    assert len(raw_of) == 12
    for query in labeler.queries:
        np.testing.assert_array_equal(query.observations, raw_of[query.key])
    on_queries = np.concatenate([expert.predict(query.observations)[0] for query in labeler.queries])
    on_raw = np.concatenate([expert.predict(states)[0] for states in raw_of.values()])
    assert np.mean(on_queries == on_raw) == 1.0
    assert not np.allclose(env.normalize_obs(np.concatenate(list(raw_of.values()))), np.concatenate(list(raw_of.values())))

    # The labels are kept raw (labeled buffer, store, a saved model) and normalised when the network samples them.
    labels, n = model.labeled_buffer, len(model.labeled_buffer)
    assert n > 0
    held = labels.observations[:n]
    where = zip(labels.iteration[:n], labels.segment[:n], labels.step[:n], strict=True)
    expected = np.stack([raw_of[(int(iteration), int(segment))][int(step)] for iteration, segment, step in where])
    np.testing.assert_array_equal(held, expected)
    for label in store.labels("normalised"):
        np.testing.assert_array_equal(label.observation, raw_of[(label.iteration, label.segment_index)][label.step])
    sampled, _ = labels.get(np.arange(n), model._vec_normalize_env)
    np.testing.assert_allclose(sampled.cpu().numpy(), env.normalize_obs(held), rtol=1e-6)
    model.save(tmp_path / "model.zip")
    loaded = ICoPro.load(tmp_path / "model.zip", env=env)
    np.testing.assert_array_equal(loaded.labeled_buffer.observations[:n], held)
    fresh = ICoPro("MlpPolicy", env, seed=0, **small)
    assert load_labels(store, fresh) == n
    np.testing.assert_array_equal(np.sort(fresh.labeled_buffer.observations[:n], axis=0), np.sort(held, axis=0))
    store.close()
