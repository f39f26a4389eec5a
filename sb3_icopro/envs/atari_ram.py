"""Put the Atari emulator's RAM in ``info``, for scripted experts and labelers that read the game state from it.

:class:`AtariRamInfoWrapper` goes outside the frame-skip wrapper (around SB3's ``AtariWrapper``;
:class:`~sb3_icopro.envs.atari.AtariProxyWrapper` with ``ram_in_info=True`` puts it there). It reads the RAM when
the outer ``step`` returns, after the last skipped frame: the state of the frame the observation ends with (the
max-pool blends it with the one before). Frame stacking (``VecFrameStack``) happens outside and changes nothing.

A step's ``info`` is read in two ways, so it carries the RAM of the last few agent steps:

- ``info["ram"]``: the RAM of the state the returned observation shows; a policy acting on that observation
  reads this (``reset`` sets it too).
- ``info["ram_history"]``: ``(depth, 128)`` RAM of that state (row 0), the state the step started from (row 1:
  the state in which this step's action was chosen), and so on back. ICoPro's queries keep each step's ``info``
  beside the observation its action was taken in, so a labeler judging that action reads row 1 (and row 2 for
  velocities). Rows from before the episode's first state repeat it.
- ``info["action_history"]``: ``(depth,)`` the action taken in the state of each row of ``ram_history`` (row 0:
  not taken yet, -1; -1 too before the episode's first state). Some games' state is not all in the RAM: Pong's
  paddle keeps moving after the action that moved it, and the earlier actions say how.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

RAM_KEY = "ram"
RAM_HISTORY_KEY = "ram_history"
ACTION_HISTORY_KEY = "action_history"


class AtariRamInfoWrapper(gym.Wrapper):
    """Adds the emulator RAM (``uint8``) to ``info`` on reset and on every step (see the module's doc).

    :param env: an ALE environment, wrapped or not (``env.unwrapped.ale`` must exist)
    :param depth: rows of ``info["ram_history"]``: the current state and ``depth - 1`` agent steps before it
    """

    def __init__(self, env: gym.Env, depth: int = 5) -> None:
        super().__init__(env)
        if not hasattr(env.unwrapped, "ale"):
            raise TypeError(f"AtariRamInfoWrapper needs an ALE environment, got {type(env.unwrapped).__name__}")
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}")
        self.depth = depth
        self._history: np.ndarray | None = None
        self._actions = np.full(depth, -1, dtype=np.int64)

    def read_ram(self) -> np.ndarray:
        """A copy of the emulator's RAM now."""
        return np.array(self.env.unwrapped.ale.getRAM(), dtype=np.uint8)  # type: ignore[attr-defined]

    def _info(self, info: dict[str, Any]) -> dict[str, Any]:
        assert self._history is not None
        return {
            **info,
            RAM_KEY: self._history[0].copy(),
            RAM_HISTORY_KEY: self._history.copy(),
            ACTION_HISTORY_KEY: self._actions.copy(),
        }

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        observation, info = self.env.reset(**kwargs)
        self._history = np.repeat(self.read_ram()[None], self.depth, axis=0)
        self._actions = np.full(self.depth, -1, dtype=np.int64)
        return observation, self._info(info)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._history is None:
            raise gym.error.ResetNeeded("Call reset() before step()")
        observation, reward, terminated, truncated, info = self.env.step(action)
        self._history = np.concatenate([self.read_ram()[None], self._history[:-1]])
        self._actions = np.concatenate([[-1, int(np.asarray(action).reshape(-1)[0])], self._actions[1:-1]])[: self.depth]
        return observation, reward, terminated, truncated, self._info(info)
