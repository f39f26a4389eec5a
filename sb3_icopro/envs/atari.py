"""Atari as in the reference: SB3's AtariWrapper preprocessing, the sign-clipped score as the proxy reward.

The agent sees sign(score change) per step, exactly what ``AtariWrapper(clip_reward=True)`` gives it; the raw
score (the true reward) stays in ``info["true_reward"]`` and the raw game score in ``info["true_episode_return"]``.
Frames are stacked outside the env, by ``VecFrameStack(env, 4)`` (rl-zoo3's ``frame_stack: 4``).

Seaquest is the reference's example of an imperfect proxy: the clipped score pays +1 for every enemy shot, and
nothing for rescuing a diver. The game needs divers: surfacing for oxygen with none aboard costs a life, and
surfacing with six earns a bonus of hundreds to thousands of points, which the clipped proxy counts as +1, the
same as one shark.
"""

from __future__ import annotations

import functools
from typing import Any

import gymnasium as gym
from stable_baselines3.common.atari_wrappers import (
    EpisodicLifeEnv,
    FireResetEnv,
    MaxAndSkipEnv,
    NoopResetEnv,
    WarpFrame,
)
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecFrameStack

from sb3_icopro.envs.atari_ram import AtariRamInfoWrapper
from sb3_icopro.envs.proxy import ProxyFn, ProxyRewardWrapper, sign_reward

REFERENCE_GAMES = ("Pong", "Freeway", "Boxing", "Seaquest", "MsPacman", "BattleZone", "Frostbite", "Alien", "Hero")
"""The games of the reference code's ICoPro experiments; their ids are ``f"{game}NoFrameskip-v4"``."""

ATARI_PROXIES: dict[str, ProxyFn] = {"sign": sign_reward}


class AtariProxyWrapper(gym.Wrapper):
    """SB3's :class:`~stable_baselines3.common.atari_wrappers.AtariWrapper` with the reward clipping as a proxy.

    The same wrappers in the same order as ``AtariWrapper(env, noop_max, frame_skip, screen_size,
    terminal_on_life_loss, clip_reward=True)``: random no-ops on reset, frame skip with max-pooling, life loss as
    terminal, FIRE on reset, 84x84 grayscale. The clipping is a
    :class:`~sb3_icopro.envs.ProxyRewardWrapper` placed below the life-loss wrapper, so ``info`` keeps the raw
    score and the episode returns it reports are whole games.

    :param env: an ``*NoFrameskip-v4`` environment
    :param noop_max: at most this many no-ops on reset (reference 30)
    :param frame_skip: agent steps are this many frames, the action repeated (reference 4)
    :param screen_size: observations are ``screen_size`` x ``screen_size`` x 1, uint8
    :param terminal_on_life_loss: a lost life ends the episode (reference: during training only)
    :param proxy: the reward the agent sees: a name of :data:`ATARI_PROXIES` or a proxy function
    :param ram_in_info: put the emulator RAM in ``info`` (for labelers that read it, e.g. the Pong expert)
    """

    def __init__(
        self,
        env: gym.Env,
        noop_max: int = 30,
        frame_skip: int = 4,
        screen_size: int = 84,
        terminal_on_life_loss: bool = True,
        proxy: str | ProxyFn = "sign",
        ram_in_info: bool = False,
    ) -> None:
        if isinstance(proxy, str):
            if proxy not in ATARI_PROXIES:
                raise ValueError(f"Unknown Atari proxy {proxy!r}: expected one of {sorted(ATARI_PROXIES)}")
            proxy = ATARI_PROXIES[proxy]
        if noop_max > 0:
            env = NoopResetEnv(env, noop_max=noop_max)
        if frame_skip > 1:
            env = MaxAndSkipEnv(env, skip=frame_skip)
        env = ProxyRewardWrapper(env, proxy)
        if terminal_on_life_loss:
            env = EpisodicLifeEnv(env)
        if "FIRE" in env.unwrapped.get_action_meanings():  # type: ignore[attr-defined,union-attr]
            env = FireResetEnv(env)
        env = WarpFrame(env, width=screen_size, height=screen_size)
        if ram_in_info:
            env = AtariRamInfoWrapper(env)
        super().__init__(env)


def make_atari_env(
    env_id: str, training: bool = True, ram_in_info: bool = False, render_mode: str | None = None, **wrapper_kwargs: Any
) -> gym.Env:
    """One Atari env with the reference preprocessing and the sign-clipped proxy (frames not stacked).

    :param env_id: e.g. ``"PongNoFrameskip-v4"``
    :param training: a lost life ends the episode (the reference does this in training, not in evaluation)
    :param ram_in_info: put the emulator RAM in ``info``
    :param render_mode: ALE's render mode (``"rgb_array"`` to record frames)
    :param wrapper_kwargs: other :class:`AtariProxyWrapper` arguments
    """
    import ale_py

    gym.register_envs(ale_py)
    env = gym.make(env_id, render_mode=render_mode)
    return AtariProxyWrapper(env, terminal_on_life_loss=training, ram_in_info=ram_in_info, **wrapper_kwargs)


def make_ale_env(game_id: str, render_mode: str | None = "rgb_array") -> gym.Env:
    """``gym.make`` of an ALE id, by default with SB3's ``make_vec_env`` render mode, in any process: a SubprocVecEnv
    worker has not imported ale_py, which registers the ids. The entry point of the benchmark's Atari ids
    (``sb3_icopro/BenchmarkPong-v4``, ...), which rl-zoo3 then wraps as it wraps the game's own id.

    :param game_id: e.g. ``"PongNoFrameskip-v4"``
    :param render_mode: ALE's render mode
    """
    import ale_py

    gym.register_envs(ale_py)
    return gym.make(game_id, render_mode=render_mode)


def make_atari_vec_env(
    env_id: str,
    n_envs: int = 1,
    seed: int | None = None,
    training: bool = True,
    frame_stack: int = 4,
    ram_in_info: bool = False,
    vec_env_cls: type[DummyVecEnv] | type[SubprocVecEnv] | None = None,
    **wrapper_kwargs: Any,
) -> VecEnv:
    """Vectorised :func:`make_atari_env` with SB3's Monitor below the preprocessing and frames stacked.

    As with SB3's ``make_atari_env``, the Monitor (and so ``rollout/ep_rew_mean``) sees the raw score of whole
    games.

    :param env_id: e.g. ``"PongNoFrameskip-v4"``
    :param n_envs: number of environments
    :param seed: seed of the first environment
    :param training: a lost life ends the episode
    :param frame_stack: frames stacked by ``VecFrameStack`` (reference 4); 0 or 1 for none
    :param ram_in_info: put the emulator RAM in ``info``
    :param vec_env_cls: ``DummyVecEnv`` (default) or ``SubprocVecEnv`` (each env in its own process)
    :param wrapper_kwargs: other :class:`AtariProxyWrapper` arguments
    """
    env = make_vec_env(
        functools.partial(make_ale_env, env_id),
        n_envs=n_envs,
        seed=seed,
        vec_env_cls=vec_env_cls,
        wrapper_class=AtariProxyWrapper,
        wrapper_kwargs={"terminal_on_life_loss": training, "ram_in_info": ram_in_info, **wrapper_kwargs},
    )
    return VecFrameStack(env, frame_stack) if frame_stack > 1 else env
