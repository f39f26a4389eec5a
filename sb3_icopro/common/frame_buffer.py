"""A replay buffer for stacked-frame observations that stores each new frame once.

SB3's replay buffers keep every observation and every next observation whole: with 4 stacked 84x84 frames that is
56 KB a transition, though consecutive stacks of one episode share all but one frame. This buffer keeps, per env, a
ring of frames in the order the env made them; a transition only records where its observation's newest frame is
and how many of its frames belong to its episode (the others are the zeros ``VecFrameStack`` pads a new episode
with). Stacks and next observations are rebuilt when they are read, equal to what SB3's buffer would have stored.

Sampling is SB3's own code (``ReplayBuffer._get_samples``, ``NStepReplayBuffer._get_samples``, so n-step returns
stop at episode ends and treat truncation as SB3 does): ``observations`` and ``next_observations`` are
:class:`StackedFrames`, read-only stand-ins for SB3's arrays that rebuild the stacks when indexed.
"""

from __future__ import annotations

import math
import warnings
from typing import Any, Literal

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.preprocessing import get_obs_shape, is_image_space, is_image_space_channels_first
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecFrameStack, VecNormalize, VecTransposeImage

try:
    import psutil
except ImportError:  # pragma: no cover
    psutil = None

ChannelsOrder = Literal["first", "last"]


def _is_full_slice(key: Any) -> bool:
    return isinstance(key, slice) and key == slice(None)


class StackedFrames:
    """The observations (or next observations) of a :class:`FrameStackReplayBuffer`, indexed like SB3's arrays.

    It stands for an array of shape ``(buffer_size, n_envs, *obs_shape)``. Indexing the position and env axes with
    integers or arrays (``observations[positions, env_indices]``, as SB3's sampling does) returns a new array of
    the rebuilt stacks; slicing both with slices alone (``observations[:, 1:2]``) returns another
    :class:`StackedFrames`, as numpy returns a view. Writing is refused: transitions are stored by ``add()``.

    :param buffer: the buffer holding the frames
    :param frame_index: (positions, envs) the frame counter of each observation's newest frame
    :param stack_depth: (positions, envs) how many of each observation's frames belong to its episode
    :param env_columns: (envs,) the buffer's env column of each env axis entry
    :param next_stack: the next observations (one frame further) instead of the observations
    """

    def __init__(
        self,
        buffer: FrameStackReplayBuffer,
        frame_index: np.ndarray,
        stack_depth: np.ndarray,
        env_columns: np.ndarray,
        next_stack: bool,
    ) -> None:
        self.buffer = buffer
        self.frame_index = frame_index
        self.stack_depth = stack_depth
        self.env_columns = env_columns
        self.next_stack = next_stack

    @property
    def shape(self) -> tuple[int, ...]:
        return (*self.frame_index.shape, *self.buffer.obs_shape)

    @property
    def dtype(self) -> np.dtype:
        return self.buffer.frames.dtype

    def __len__(self) -> int:
        return len(self.frame_index)

    def __getitem__(self, key: Any) -> Any:
        keys = key if isinstance(key, tuple) else (key,)
        while len(keys) > 2 and (keys[-1] is Ellipsis or _is_full_slice(keys[-1])):  # SB3: observations[inds, envs, :]
            keys = keys[:-1]
        if len(keys) > 2:
            raise IndexError("StackedFrames takes (positions, env indices) only: index the rebuilt stacks afterwards")
        key = keys
        if all(isinstance(part, slice) for part in keys):
            columns = self.env_columns[keys[1]] if len(keys) == 2 else self.env_columns
            return StackedFrames(self.buffer, self.frame_index[key], self.stack_depth[key], columns, self.next_stack)
        newest = self.frame_index[key]
        depth = self.stack_depth[key].astype(np.int64)
        if self.next_stack:
            # One frame further; a slot never written (depth 0) stays all zeros, as in SB3's zero-filled arrays.
            newest = newest + 1
            depth = np.where(depth > 0, np.minimum(depth + 1, self.buffer.n_stack), 0)
        columns = np.broadcast_to(self.env_columns, self.frame_index.shape)[key]
        return self.buffer.rebuild_stacks(newest, depth, columns)

    def __setitem__(self, key: Any, value: Any) -> None:
        raise TypeError("FrameStackReplayBuffer rebuilds its observations from frames: store transitions with add()")

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        raise TypeError("StackedFrames would rebuild the whole buffer: index it, e.g. observations[positions, env_indices]")


class FrameStackReplayBuffer(NStepReplayBuffer):
    """SB3's replay buffer for stacked-frame observations, storing each new frame once; 1-step or n-step.

    A drop-in ``replay_buffer_class`` for SB3's DQN and for ICoPro and its baselines (which choose it by themselves
    for a ``VecFrameStack`` of images). Samples, n-step returns and the RNG calls that draw them are those of SB3's
    ``ReplayBuffer`` (``n_steps=1``) or ``NStepReplayBuffer``; only the storage differs.

    Each ``add()`` stores the newest frame of the next observation. An observation that does not continue the
    env's previous next observation (a new episode, or ``env.reset()`` between two ``learn()`` calls) also stores
    its own frames, leading all-zero frames (``VecFrameStack``'s padding) excepted. A next observation must be the
    observation shifted by one frame (as ``VecFrameStack`` makes them, terminal observations included); anything
    else is refused with an error. Frames live in a ring sized for ``buffer_size`` transitions plus
    ``frame_reserve``; when episodes start so often that it would overwrite frames still in use, it grows (with a
    warning).

    :param buffer_size: the most transitions held, all envs together
    :param observation_space: the stacked observation space (a Box)
    :param action_space: the action space
    :param device: where sampled tensors go
    :param n_envs: number of envs
    :param optimize_memory_usage: must be False (frames are stored once already)
    :param handle_timeout_termination: treat ``TimeLimit.truncated`` as a timeout, not a termination (as SB3)
    :param n_stack: frames per observation
    :param channels_order: the axis frames are stacked on: ``"first"`` (``(n_stack * C, H, W)``, what a CNN policy
        sees after ``VecTransposeImage``) or ``"last"`` (``(H, W, n_stack * C)``); ``None`` guesses as
        ``VecFrameStack`` does (the smallest axis of an image space, else the last)
    :param n_steps: n of the n-step returns; 1 samples as SB3's ``ReplayBuffer``
    :param gamma: discount of the n-step returns
    :param frame_reserve: frames held beyond one per transition, as a fraction of the per-env buffer size (for the
        frames of episode starts, one per episode with ``VecFrameStack``)
    """

    observations: StackedFrames  # type: ignore[assignment]
    next_observations: StackedFrames  # type: ignore[assignment]

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: Any = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        n_stack: int | None = None,
        channels_order: ChannelsOrder | None = None,
        n_steps: int = 1,
        gamma: float = 0.99,
        frame_reserve: float = 0.04,
    ) -> None:
        if optimize_memory_usage:
            raise ValueError("FrameStackReplayBuffer stores each frame once already: leave optimize_memory_usage False")
        if not isinstance(observation_space, spaces.Box):
            raise TypeError(f"FrameStackReplayBuffer needs a Box observation space, got {observation_space}")
        if n_stack is None or not 1 <= n_stack <= 255:
            raise ValueError(f"FrameStackReplayBuffer needs n_stack, the frames per observation (1-255), got {n_stack}")
        if channels_order is None:
            image = is_image_space(observation_space, check_channels=False)
            channels_order = "first" if image and is_image_space_channels_first(observation_space) else "last"
        if channels_order not in ("first", "last"):
            raise ValueError(f"channels_order must be 'first' or 'last', got {channels_order!r}")
        if frame_reserve < 0:
            raise ValueError(f"frame_reserve must be >= 0, got {frame_reserve}")
        # SB3's constructor with an observation space of zero size: it sets up actions, rewards, dones and timeouts
        # as for any replay buffer, and observation arrays of no bytes, which the frame ring replaces.
        super().__init__(
            buffer_size,
            spaces.Box(0, 1, (0,), np.uint8),
            action_space,
            device,
            n_envs=n_envs,
            handle_timeout_termination=handle_timeout_termination,
            n_steps=n_steps,
            gamma=gamma,
        )
        self.observation_space = observation_space
        self.obs_shape = get_obs_shape(observation_space)  # type: ignore[assignment]
        self.n_stack = n_stack
        self.channels_order = channels_order
        self.stack_axis = 0 if channels_order == "first" else len(self.obs_shape) - 1
        stacked = self.obs_shape[self.stack_axis]
        if stacked % n_stack != 0:
            raise ValueError(
                f"Observations of shape {self.obs_shape} do not stack {n_stack} frames on their "
                f"{channels_order} axis ({stacked} is not a multiple of {n_stack}): check n_stack and channels_order"
            )
        frame_shape = list(self.obs_shape)
        frame_shape[self.stack_axis] = stacked // n_stack
        self.frame_shape: tuple[int, ...] = tuple(frame_shape)

        capacity = self.buffer_size + n_stack + 1 + math.ceil(frame_reserve * self.buffer_size)
        self.frames = np.zeros((capacity, self.n_envs, *self.frame_shape), dtype=observation_space.dtype)
        self.frame_index = np.zeros((self.buffer_size, self.n_envs), dtype=np.int64)
        self.stack_depth = np.zeros((self.buffer_size, self.n_envs), dtype=np.uint8)
        self.frames_written = np.zeros(self.n_envs, dtype=np.int64)
        # Each env's latest next observation (whole), to tell whether the following observation continues it.
        self._last_next_obs = np.zeros((self.n_envs, *self.obs_shape), dtype=observation_space.dtype)
        self._last_next_depth = np.zeros(self.n_envs, dtype=np.int64)
        columns = np.arange(self.n_envs)
        self.observations = StackedFrames(self, self.frame_index, self.stack_depth, columns, next_stack=False)
        self.next_observations = StackedFrames(self, self.frame_index, self.stack_depth, columns, next_stack=True)
        if psutil is not None and self.frames.nbytes > psutil.virtual_memory().available:
            warnings.warn(
                f"This system does not have apparently enough memory to store the frames of the replay buffer "
                f"{self.frames.nbytes / 1e9:.2f}GB > {psutil.virtual_memory().available / 1e9:.2f}GB"
            )

    @property
    def frame_capacity(self) -> int:
        """Frames the ring holds per env."""
        return len(self.frames)

    # ------------------------------------------------------------------------------------------------ storing
    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        obs = np.asarray(obs).reshape((self.n_envs, *self.obs_shape))
        next_obs = np.asarray(next_obs).reshape((self.n_envs, *self.obs_shape))
        for env_index in range(self.n_envs):
            self._add_frames(env_index, obs[env_index], next_obs[env_index])
        # From here on as SB3's ReplayBuffer.add.
        self.actions[self.pos] = np.array(action).reshape((self.n_envs, self.action_dim))
        self.rewards[self.pos] = np.array(reward)
        self.dones[self.pos] = np.array(done)
        if self.handle_timeout_termination:
            self.timeouts[self.pos] = np.array([info.get("TimeLimit.truncated", False) for info in infos])
        self.pos += 1
        if self.pos == self.buffer_size:
            self.full = True
            self.pos = 0

    def _split(self, stack: np.ndarray) -> np.ndarray:
        """(n_stack, *frame_shape): the frames of one stack, oldest first."""
        if self.stack_axis == 0:
            return stack.reshape(self.n_stack, *self.frame_shape)
        return np.moveaxis(stack.reshape(*self.obs_shape[:-1], self.n_stack, self.frame_shape[-1]), -2, 0)

    def _add_frames(self, env_index: int, obs: np.ndarray, next_obs: np.ndarray) -> None:
        obs_frames, next_frames = self._split(obs), self._split(next_obs)
        if not np.array_equal(next_frames[:-1], obs_frames[1:]):
            raise ValueError(
                f"FrameStackReplayBuffer: the next observation of env {env_index} is not its observation shifted by one "
                f"frame: the observations are not stacks of n_stack={self.n_stack} frames on the {self.channels_order} "
                "axis (pass the right n_stack and channels_order, or use SB3's ReplayBuffer / NStepReplayBuffer)"
            )
        continues = self._last_next_depth[env_index] > 0 and np.array_equal(obs, self._last_next_obs[env_index])
        if continues:
            depth = int(self._last_next_depth[env_index])
            new_frames = next_frames[-1:]
        else:
            # Leading all-zero frames are VecFrameStack's padding of a new episode: rebuilt as zeros, not stored.
            padding = next((k for k in range(self.n_stack - 1) if obs_frames[k].any()), self.n_stack - 1)
            depth = self.n_stack - padding
            new_frames = np.concatenate([obs_frames[padding:], next_frames[-1:]])
        self._make_room(env_index, len(new_frames))
        counters = self.frames_written[env_index] + np.arange(len(new_frames))
        self.frames[counters % self.frame_capacity, env_index] = new_frames
        self.frames_written[env_index] += len(new_frames)
        self.frame_index[self.pos, env_index] = self.frames_written[env_index] - 2
        self.stack_depth[self.pos, env_index] = depth
        self._last_next_obs[env_index] = next_obs
        self._last_next_depth[env_index] = min(depth + 1, self.n_stack)

    def _make_room(self, env_index: int, n_new: int) -> None:
        """Grow the ring if writing ``n_new`` frames would overwrite frames of a transition that stays."""
        written = self.frames_written[env_index] + n_new
        lowest = written - 1 - self.n_stack  # the first frame the new transition's observation may read
        if self.full:
            oldest = (self.pos + 1) % self.buffer_size  # slot `pos` is being overwritten
            has_oldest = oldest != self.pos
        else:
            oldest, has_oldest = 0, self.pos > 0
        if has_oldest:
            lowest = min(lowest, int(self.frame_index[oldest, env_index]) - self.n_stack + 1)
        needed = int(written - lowest)
        if needed > self.frame_capacity:
            self._grow(max(needed, self.frame_capacity + self.frame_capacity // 4))

    def _grow(self, capacity: int) -> None:
        old, old_capacity = self.frames, self.frame_capacity
        self.frames = np.zeros((capacity, *old.shape[1:]), dtype=old.dtype)
        for env_index, written in enumerate(self.frames_written.tolist()):
            counters = np.arange(max(written - old_capacity, 0), written)
            self.frames[counters % capacity, env_index] = old[counters % old_capacity, env_index]
        warnings.warn(
            f"FrameStackReplayBuffer: episodes start more often than frame_reserve allows; its frame ring grew from "
            f"{old_capacity} to {capacity} frames per env ({self.frames.nbytes / 1e9:.2f} GB)"
        )

    def reset(self) -> None:
        super().reset()
        self._last_next_depth[:] = 0

    # ------------------------------------------------------------------------------------------------ reading
    def rebuild_stacks(self, newest: np.ndarray, depth: np.ndarray, env_columns: np.ndarray) -> np.ndarray:
        """Stacks from the frame ring, of shape ``(*newest.shape, *obs_shape)``.

        :param newest: frame counters of each stack's newest frame
        :param depth: how many of each stack's frames are real; the older ones are zeros
        :param env_columns: env column of each stack
        """
        newest, depth, env_columns = np.asarray(newest), np.asarray(depth), np.asarray(env_columns)
        offsets = np.arange(1 - self.n_stack, 1)  # oldest frame first
        counters = newest[..., None] + offsets
        stacks = self.frames[counters % self.frame_capacity, env_columns[..., None]]
        padding = offsets < 1 - depth[..., None]
        if padding.any():
            stacks[padding] = 0
        lead = newest.shape
        if self.stack_axis == 0:
            return stacks.reshape(*lead, *self.obs_shape)
        return np.moveaxis(stacks, len(lead), -2).reshape(*lead, *self.obs_shape)

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> ReplayBufferSamples:
        if self.n_steps == 1:
            return ReplayBuffer._get_samples(self, batch_inds, env)
        return super()._get_samples(batch_inds, env)


def frame_stack_of(env: VecEnv, observation_space: spaces.Space) -> tuple[int, ChannelsOrder] | None:
    """``(n_stack, channels_order)`` of a ``VecFrameStack`` of images in ``env``, or None.

    ``channels_order`` is that of ``observation_space`` (what the replay buffer stores): a ``VecTransposeImage``
    above the stack moves its frames to the first axis. None when ``env`` has no ``VecFrameStack``, stacks fewer
    than 2 frames, or when ``observation_space`` is not an image space whose shape follows from the stack's.

    :param env: the training env
    :param observation_space: the observation space the algorithm (and its replay buffer) uses
    """
    stack = None
    transposed = False
    wrapper: VecEnv = env
    while isinstance(wrapper, VecEnvWrapper):
        if isinstance(wrapper, VecFrameStack):
            stack = wrapper
            break
        transposed = transposed or isinstance(wrapper, VecTransposeImage)
        wrapper = wrapper.venv
    if stack is None or not isinstance(stack.observation_space, spaces.Box) or not isinstance(observation_space, spaces.Box):
        return None
    if not is_image_space(observation_space, check_channels=False):
        return None
    n_stack = stack.stacked_obs.n_stack
    order: ChannelsOrder = "first" if stack.stacked_obs.channels_first else "last"
    if n_stack < 2:
        return None
    if observation_space.shape == stack.observation_space.shape and not transposed:
        return n_stack, order
    if transposed and order == "last":
        height, width, channels = stack.observation_space.shape
        if observation_space.shape == (channels, height, width):
            return n_stack, "first"
    return None
