"""What the replay buffer does not keep but a labeler may look at: infos and frames of the current iteration.

Only the newest iteration can be queried, so only its steps are kept; frames are stored zlib-compressed.
"""

from __future__ import annotations

import zlib
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

# Names for envs that have none of their own, by the class of the unwrapped env (gymnasium's CartPole: 0 pushes the
# cart to the left, 1 to the right).
_DEFAULT_ACTION_NAMES = {"CartPoleEnv": ["push left", "push right"]}
# Large entries SB3 adds to infos that a labeler never needs.
_DROPPED_INFO_KEYS = ("terminal_observation",)

# Every value asked of the envs here is plain data (strings, a config dict): an env of a SubprocVecEnv lives in a
# worker process, and a worker dies on any error while it answers, a missing attribute (hence has_attr first) or a
# value it cannot pickle (a live env that has rendered holds pygame surfaces: CartPole, highway-env).


def action_names_of(env: VecEnv) -> list[str] | None:
    """The env's own action names: Atari's action meanings, highway-env's meta-action names, or None.

    Safe with every VecEnv SB3 ships (a ``SubprocVecEnv``'s workers are only asked for plain data, see above).
    """
    for getter in (_atari_action_names, _highway_action_names):
        names = getter(env)
        if names:
            return [str(name) for name in names]
    return None


def display_action_names(env: VecEnv) -> list[str] | None:
    """The action names shown to a person: :func:`action_names_of`, else a default for a known env (CartPole).

    The default is looked up by the class of the unwrapped env, which only an env in this process can show
    (``DummyVecEnv``); give a ``SubprocVecEnv``'s names to the labeler instead (e.g. the web labeler's
    ``action_names``).
    """
    names = action_names_of(env)
    if names is None and isinstance(env.unwrapped, DummyVecEnv):
        unwrapped = env.get_attr("unwrapped", indices=[0])[0]
        names = _DEFAULT_ACTION_NAMES.get(type(unwrapped).__name__)
    return names


def _atari_action_names(env: VecEnv) -> list[str] | None:
    if not env.has_attr("get_action_meanings"):
        return None
    return env.env_method("get_action_meanings", indices=[0])[0]


def _highway_action_names(env: VecEnv) -> list[str] | None:
    """highway-env's action names, from its config: the live ``action_type`` holds the env, which cannot be pickled."""
    if not (env.has_attr("action_type") and env.has_attr("config")):
        return None
    config = env.get_attr("config", indices=[0])[0]
    try:
        from highway_env.envs.common.action import action_factory

        # highway-env's own reading of its action config; an action type that needs the env to build has no names.
        actions = getattr(action_factory(None, config["action"]), "actions", None)  # type: ignore[arg-type]
    except (ImportError, AttributeError, KeyError, TypeError):
        return None
    return None if actions is None else [actions[index] for index in sorted(actions)]


class _CompressedFrame:
    __slots__ = ("data", "dtype", "shape")

    def __init__(self, frame: np.ndarray) -> None:
        frame = np.ascontiguousarray(frame)
        self.shape, self.dtype = frame.shape, frame.dtype
        self.data = zlib.compress(frame.tobytes(), 1)

    def decompress(self) -> np.ndarray:
        return np.frombuffer(zlib.decompress(self.data), dtype=self.dtype).reshape(self.shape)


class IterationRecorder:
    """Infos (and, when asked for, rendered frames) of the current iteration, keyed by replay-buffer position.

    :param record_frames: also keep a frame of each state (costs one ``render`` per step)
    """

    def __init__(self, record_frames: bool = False) -> None:
        self.record_frames = record_frames
        self._infos: dict[int, list[dict[str, Any]]] = {}
        self._frames: dict[int, list[_CompressedFrame]] = {}
        self._pending_frames: list[np.ndarray] | None = None

    def start_iteration(self, env: VecEnv) -> None:
        """Forget the previous iteration; capture the frames of the states the next step starts from."""
        self._infos.clear()
        self._frames.clear()
        self._pending_frames = self._capture(env) if self.record_frames else None

    def record_step(self, position: int, infos: list[dict[str, Any]], env: VecEnv) -> None:
        """Keep the infos of the step stored at ``position`` and the frame of the state it started from."""
        self._infos[position] = [{k: v for k, v in info.items() if k not in _DROPPED_INFO_KEYS} for info in infos]
        if self.record_frames:
            if self._pending_frames is not None:
                self._frames[position] = [_CompressedFrame(frame) for frame in self._pending_frames]
            # After an auto-reset the render shows the new episode's first state: the next step's start state.
            self._pending_frames = self._capture(env)

    def infos(self, positions: np.ndarray, env_index: int) -> list[dict[str, Any]]:
        return [self._infos.get(int(pos), [{}] * (env_index + 1))[env_index] for pos in positions]

    def frames(self, positions: np.ndarray, env_index: int) -> list[np.ndarray] | None:
        if not self.record_frames:
            return None
        missing = [int(pos) for pos in positions if int(pos) not in self._frames]
        if missing:
            raise RuntimeError(f"No frames were recorded for buffer positions {missing[:5]}")
        return [self._frames[int(pos)][env_index].decompress() for pos in positions]

    @staticmethod
    def _capture(env: VecEnv) -> list[np.ndarray]:
        images = env.get_images()
        if not images or any(image is None for image in images):
            raise RuntimeError(
                "The labeler needs frames but the environment renders none: create it with render_mode='rgb_array'"
            )
        return [np.asarray(image) for image in images]
