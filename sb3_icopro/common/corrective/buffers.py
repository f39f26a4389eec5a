"""Which replay buffer a corrective algorithm gets, and the keyword arguments it is built with."""

from __future__ import annotations

from typing import Any

from gymnasium import spaces
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.vec_env import VecEnv

from sb3_icopro.common.frame_buffer import FrameStackReplayBuffer, frame_stack_of


def choose_replay_buffer(
    *,
    chosen_by_user: bool,
    buffer_class: type[ReplayBuffer] | None,
    buffer_kwargs: dict[str, Any],
    env: VecEnv | None,
    observation_space: spaces.Space,
    n_steps: int,
    gamma: float,
    algorithm: str,
) -> type[ReplayBuffer] | None:
    """The user's buffer class if given; else a frame buffer for a ``VecFrameStack`` of images; else ``None`` (SB3
    chooses from ``n_steps`` and the spaces).

    ``buffer_kwargs`` is completed in place: a frame buffer gets its stack, an n-step buffer ``n_steps`` and
    ``gamma`` (SB3 gives them only to a buffer it chose itself). Without an env (after ``load()``), a frame buffer
    chosen before is kept.

    :param chosen_by_user: whether the user gave ``replay_buffer_class`` (then it is used as given)
    :param buffer_class: the class chosen so far (the user's, or the one chosen before saving)
    :param buffer_kwargs: the buffer's keyword arguments, updated in place
    :param env: the env, if any
    :param observation_space: the model's observation space
    :param n_steps: the model's n of the n-step return
    :param gamma: the model's discount factor
    :param algorithm: the class name, for the message
    :raises ValueError: when ``buffer_kwargs`` sets ``n_steps`` or ``gamma`` to another value than the model's
    """
    if not chosen_by_user:
        stack = frame_stack_of(env, observation_space) if env is not None else None
        if stack is not None:
            buffer_class = FrameStackReplayBuffer
            buffer_kwargs.update(n_stack=stack[0], channels_order=stack[1])
        elif env is not None or buffer_class is not FrameStackReplayBuffer:
            buffer_class = None  # SB3 chooses (again, after load()) from n_steps and the spaces
            for key in ("n_stack", "channels_order"):
                buffer_kwargs.pop(key, None)
    if buffer_class is not None and issubclass(buffer_class, NStepReplayBuffer):
        for name, value in (("n_steps", n_steps), ("gamma", gamma)):
            if buffer_kwargs.setdefault(name, value) != value:
                raise ValueError(
                    f"replay_buffer_kwargs has {name}={buffer_kwargs[name]}, the model {name}={value}: give it once, "
                    f"as {algorithm}'s {name}"
                )
    return buffer_class


__all__ = ["choose_replay_buffer"]
