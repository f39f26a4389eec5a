"""The labeled buffer D_L: (observation, corrective action) pairs that are never evicted.

Each label remembers where it came from in the environment replay buffer, so the propagation phase can replace the
pseudo-label a^TGT of a labeled transition by its stored label. When the replay buffer wraps around and overwrites
that transition, the link is dropped but the label stays.

Actions are integers for a Discrete action space and float vectors for a Box one (as the labeler gave them, in the
env's own units, not scaled to [-1, 1]); an unknown agent action is -1, or a row of NaN for a Box space.
"""

from __future__ import annotations

import io
import json
import logging
import os
import pathlib
from collections.abc import Iterator, Mapping
from typing import Any, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_obs_shape
from stable_baselines3.common.utils import get_device, obs_as_tensor
from stable_baselines3.common.vec_env import VecNormalize

from sb3_icopro.labels.types import LabelSource, Observation, StoredLabel, observation_length

SCHEMA_VERSION = 1
_META_KEY = "__meta__"
_OBS_PREFIX = "observations"
# Per-label fields, all of shape (capacity,), except the actions' for a Box space: (capacity, *action_shape) floats.
_FIELDS = ("actions", "agent_actions", "is_correction", "iteration", "segment", "step", "env_position", "env_index")
_ACTION_FIELDS = ("actions", "agent_actions")


class LabelBufferFullError(RuntimeError):
    """The labeled buffer has no room for the new labels; nothing of the batch was stored."""


class LabeledBuffer:
    """Storage for labels: observations, corrective actions and where each came from.

    :param capacity: the most labels it can hold (labels are never evicted)
    :param observation_space: the policy's observation space
    :param action_space: the action space: Discrete (integer labels) or Box (float vectors)
    :param device: where sampled tensors go
    """

    def __init__(
        self,
        capacity: int,
        observation_space: spaces.Space,
        action_space: spaces.Discrete | spaces.Box,
        device: th.device | str = "auto",
    ) -> None:
        if capacity < 1:
            raise ValueError(f"LabeledBuffer capacity must be >= 1, got {capacity}")
        if not isinstance(action_space, spaces.Discrete | spaces.Box):
            raise TypeError(f"LabeledBuffer needs a Discrete or Box action space, got {action_space}")
        self.capacity = capacity
        self.observation_space = observation_space
        self.action_space = action_space
        self.device = get_device(device)
        self.size = 0
        obs_shape = get_obs_shape(observation_space)
        self.observations: Observation
        if isinstance(observation_space, spaces.Dict):
            self.observations = {
                key: np.zeros((capacity, *shape), dtype=observation_space[key].dtype)  # type: ignore[misc]
                for key, shape in obs_shape.items()  # type: ignore[union-attr]
            }
        else:
            self.observations = np.zeros((capacity, *obs_shape), dtype=observation_space.dtype)  # type: ignore[misc]
        for name in _FIELDS:
            setattr(self, name, np.full(capacity, -1, dtype=np.int64))
        if isinstance(action_space, spaces.Box):
            for name in _ACTION_FIELDS:
                setattr(self, name, np.full((capacity, *action_space.shape), np.nan, dtype=np.float32))
        self.env_links = np.full((0, 1), -1, dtype=np.int64)

    # ----------------------------------------------------------------------------------------------- links to D_env
    def attach_env_buffer(self, buffer_size: int, n_envs: int) -> None:
        """Size the (position, env) -> label index table for an environment replay buffer.

        Links of the stored labels are rebuilt from their recorded positions when those fit the new buffer.
        """
        self.env_links = np.full((buffer_size, n_envs), -1, dtype=np.int64)
        for index in range(self.size):
            pos, env = self.env_position[index], self.env_index[index]  # type: ignore[attr-defined]
            if 0 <= pos < buffer_size and 0 <= env < n_envs:
                self.env_links[pos, env] = index
            else:
                self.env_position[index] = -1  # type: ignore[attr-defined]

    def detach_env_buffer(self) -> None:
        """Forget every link into the environment buffer (its content is gone, e.g. after loading a model)."""
        self.env_position[: self.size] = -1  # type: ignore[attr-defined]
        self.env_links[:] = -1

    def forget_env_position(self, position: int) -> None:
        """The environment buffer is about to overwrite ``position``: drop links to it, keep the labels."""
        if position >= len(self.env_links):
            return
        linked = self.env_links[position]
        self.env_position[linked[linked >= 0]] = -1  # type: ignore[attr-defined]
        self.env_links[position] = -1

    def label_actions_at(self, positions: np.ndarray, env_indices: np.ndarray) -> np.ndarray:
        """Stored label action of each (position, env) transition, -1 where it has none (a row of NaN for Box)."""
        links = self.env_links[positions, env_indices]
        if self.is_box:
            linked = (links >= 0).reshape(-1, *([1] * len(self.actions.shape[1:])))  # type: ignore[attr-defined]
            return np.where(linked, self.actions[np.maximum(links, 0)], np.nan)  # type: ignore[attr-defined]
        return np.where(links >= 0, self.actions[np.maximum(links, 0)], -1)  # type: ignore[attr-defined]

    @property
    def is_box(self) -> bool:
        """Whether the labels are float action vectors (a Box action space)."""
        return isinstance(self.action_space, spaces.Box)

    def corrected_at(self, positions: np.ndarray, env_indices: np.ndarray) -> np.ndarray:
        """Whether each (position, env) transition carries a correction (not an "all good" label)."""
        links = self.env_links[positions, env_indices]
        return (links >= 0) & (self.is_correction[np.maximum(links, 0)] == 1)  # type: ignore[attr-defined]

    # ------------------------------------------------------------------------------------------------------ adding
    def add(
        self,
        observations: Observation,
        actions: np.ndarray,
        agent_actions: np.ndarray | None = None,
        is_correction: np.ndarray | None = None,
        iteration: int = -1,
        segment: int = -1,
        steps: np.ndarray | None = None,
        env_positions: np.ndarray | None = None,
        env_index: int = -1,
    ) -> np.ndarray:
        """Append labels; all or nothing.

        :param observations: ``(N, *obs_shape)`` labeled states, raw as the environment buffer stores them
        :param actions: (N,) corrective actions; ``(N, *action_shape)`` within the bounds for a Box space
        :param agent_actions: (N,) what the agent did there (-1 when unknown); for a Box space
            ``(N, *action_shape)`` (NaN when unknown)
        :param is_correction: (N,) True for a correction, False for an "all good" label
        :param iteration: the iteration that produced them
        :param segment: the segment index within the iteration
        :param steps: (N,) step indices within the segment
        :param env_positions: (N,) positions in the environment buffer (-1 when not from it)
        :param env_index: which vectorised env played them
        :return: the indices of the new labels
        :raises LabelBufferFullError: when the labels do not fit
        """
        if isinstance(self.action_space, spaces.Box):
            actions = self._box_actions(actions, "Label actions")
            agent_actions = None if agent_actions is None else self._box_actions(agent_actions, "Agent actions", len(actions))
            n = len(actions)
            bad = ~np.isfinite(actions).all(axis=1) | (actions < self.action_space.low.reshape(1, -1)).any(axis=1)
            bad |= (actions > self.action_space.high.reshape(1, -1)).any(axis=1)
            if bad.any():
                raise ValueError(
                    f"Label actions must be finite and within the action space's bounds [{self.action_space.low.tolist()}, "
                    f"{self.action_space.high.tolist()}]; labels {np.flatnonzero(bad).tolist()} are not: "
                    f"{actions[bad].tolist()}"
                )
        else:
            actions = np.asarray(actions, dtype=np.int64).reshape(-1)
            n = len(actions)
        if observation_length(observations) != n:
            raise ValueError(f"{observation_length(observations)} observations for {n} actions")
        space = self.action_space
        if isinstance(space, spaces.Discrete) and n and (actions.min() < 0 or actions.max() >= space.n):
            raise ValueError(f"Label actions must lie in 0..{space.n - 1}, got {actions.tolist()}")
        if self.size + n > self.capacity:
            raise LabelBufferFullError(
                f"The labeled buffer holds {self.size} of {self.capacity} labels and cannot take {n} more; "
                "raise `labeled_buffer_size` (labels are never evicted)"
            )
        indices = np.arange(self.size, self.size + n)
        if isinstance(self.observations, dict):
            assert isinstance(observations, dict)
            for key, array in self.observations.items():
                array[indices] = np.asarray(observations[key]).reshape(n, *array.shape[1:])
        else:
            self.observations[indices] = np.asarray(observations).reshape(n, *self.observations.shape[1:])
        default = np.full(n, -1, dtype=np.int64)
        values = {
            "actions": actions,
            "agent_actions": default if agent_actions is None else agent_actions,
            "is_correction": np.ones(n, dtype=np.int64) if is_correction is None else is_correction,
            "iteration": np.full(n, iteration),
            "segment": np.full(n, segment),
            "step": np.arange(n) if steps is None else steps,
            "env_position": default if env_positions is None else env_positions,
            "env_index": np.full(n, env_index if env_positions is not None else -1),
        }
        for name, value in values.items():
            if self.is_box and name in _ACTION_FIELDS:
                getattr(self, name)[indices] = np.nan if value is default else value
            else:
                getattr(self, name)[indices] = np.asarray(value, dtype=np.int64).reshape(-1)
        self.size += n
        if env_positions is not None and len(self.env_links):
            self.env_links[np.asarray(env_positions), env_index] = indices
        return indices

    def _box_actions(self, actions: np.ndarray, what: str, n: int | None = None) -> np.ndarray:
        """``actions`` as an ``(N, *action_shape)`` float32 array, or a ValueError naming the wrong shape."""
        shape = tuple(self.action_space.shape or ())
        array = np.asarray(actions, dtype=np.float32)
        if array.shape[1:] != shape or (n is not None and len(array) != n):
            expected = f"({n if n is not None else 'N'}, {', '.join(map(str, shape))})"
            raise ValueError(f"{what} must have shape {expected} for the action space {self.action_space}, got {array.shape}")
        return array

    # ---------------------------------------------------------------------------------------------------- sampling
    def __len__(self) -> int:
        return self.size

    def get(self, indices: np.ndarray, env: VecNormalize | None = None) -> tuple[th.Tensor | dict[str, th.Tensor], th.Tensor]:
        """Observations (normalised like the replay buffer's) and label actions of ``indices``, as tensors."""
        obs: Any
        if isinstance(self.observations, dict):
            obs = {key: array[indices] for key, array in self.observations.items()}
        else:
            obs = self.observations[indices]
        if env is not None:
            obs = env.normalize_obs(obs)
        return obs_as_tensor(obs, self.device), th.as_tensor(self.actions[indices], device=self.device)  # type: ignore[attr-defined]

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> tuple[th.Tensor | dict[str, th.Tensor], th.Tensor]:
        """A batch of labels drawn uniformly with replacement."""
        return self.get(self.sample_indices(batch_size), env)

    def sample_indices(self, batch_size: int) -> np.ndarray:
        """Indices of ``batch_size`` labels drawn uniformly with replacement."""
        if self.size == 0:
            raise ValueError("Cannot sample from an empty labeled buffer")
        return np.random.randint(0, self.size, size=batch_size)

    def balance_weights(self, indices: np.ndarray, correction_share: float | None) -> th.Tensor | None:
        """Loss weights that give corrections ``correction_share`` of the labels' total weight.

        With ``C`` corrections and ``G`` "all good" labels among ``N = C + G``, a correction weighs
        ``correction_share * N / C`` and an "all good" label ``(1 - correction_share) * N / G``, so the weights
        average 1 over the buffer and an epoch's loss is the two kinds' losses mixed in that proportion.

        :param indices: the labels of a batch
        :param correction_share: in [0, 1]; None: every label weighs 1 (the reference)
        :return: (len(indices),) weights on the buffer's device, or None when every weight would be 1
        """
        n_corrections = self.n_corrections
        n_all_good = self.size - n_corrections
        if correction_share is None or n_corrections == 0 or n_all_good == 0:
            return None
        is_correction = self.is_correction[indices] == 1  # type: ignore[attr-defined]
        weights = np.where(
            is_correction, correction_share * self.size / n_corrections, (1 - correction_share) * self.size / n_all_good
        )
        return th.as_tensor(weights, dtype=th.float32, device=self.device)

    def shuffled_batches(self, batch_size: int) -> Iterator[np.ndarray]:
        """Index batches of one shuffled epoch over all labels."""
        order = np.random.permutation(self.size)
        for start in range(0, self.size, batch_size):
            yield order[start : start + batch_size]

    @property
    def n_corrections(self) -> int:
        return int(self.is_correction[: self.size].sum())  # type: ignore[attr-defined]

    # -------------------------------------------------------------------------------------------------- persisting
    def to_bytes(self) -> bytes:
        """Serialise the labels as an ``.npz`` archive (no pickle)."""
        arrays: dict[str, np.ndarray] = {name: getattr(self, name)[: self.size] for name in _FIELDS}
        if isinstance(self.observations, dict):
            for key, array in self.observations.items():
                arrays[f"{_OBS_PREFIX}.{key}"] = array[: self.size]
        else:
            arrays[_OBS_PREFIX] = self.observations[: self.size]
        meta = {"schema_version": SCHEMA_VERSION, "size": self.size, "capacity": self.capacity}
        arrays[_META_KEY] = np.array(json.dumps(meta))
        stream = io.BytesIO()
        np.savez_compressed(stream, **arrays)  # type: ignore[arg-type]
        return stream.getvalue()

    def save(self, path: str | pathlib.Path) -> None:
        """Write the labels to ``path`` atomically (temporary file, fsync, rename)."""
        path = pathlib.Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as file:
            file.write(self.to_bytes())
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp, path)

    def load_bytes(self, data: bytes, source: str = "labels") -> None:
        """Append the labels serialised by :meth:`to_bytes` (checked against this buffer's spaces first)."""
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as archive:
                arrays = {name: archive[name] for name in archive.files}
        except Exception as error:  # np.load raises several types for a damaged archive
            raise ValueError(f"{source}: not a readable labeled-buffer archive ({error})") from error
        if _META_KEY not in arrays:
            raise ValueError(f"{source}: no metadata, not a labeled-buffer archive")
        meta = json.loads(str(arrays[_META_KEY]))
        if meta.get("schema_version") != SCHEMA_VERSION:
            raise ValueError(f"{source}: schema version {meta.get('schema_version')}, expected {SCHEMA_VERSION}")
        n = int(meta["size"])
        missing = [name for name in _FIELDS if name not in arrays]
        if missing:
            raise ValueError(f"{source}: missing fields {missing}")
        obs: Any
        expected: Any
        got: Any
        if isinstance(self.observations, dict):
            obs = {key: arrays.get(f"{_OBS_PREFIX}.{key}") for key in self.observations}
            expected = {key: array.shape[1:] for key, array in self.observations.items()}
            got = {key: None if value is None else value.shape[1:] for key, value in obs.items()}
        else:
            obs = arrays.get(_OBS_PREFIX)
            expected, got = self.observations.shape[1:], None if obs is None else obs.shape[1:]
        if got != expected:
            raise ValueError(f"{source}: observation shape {got} does not match this model's {expected}")
        for name in _ACTION_FIELDS:
            if arrays[name].shape[1:] != getattr(self, name).shape[1:]:
                raise ValueError(
                    f"{source}: {name} of shape {arrays[name].shape[1:]} per label do not match this model's "
                    f"{getattr(self, name).shape[1:]} (action space {self.action_space})"
                )
        if self.size + n > self.capacity:
            raise LabelBufferFullError(f"{source}: {n} labels do not fit ({self.size} of {self.capacity} used)")
        indices = self.add(
            obs,
            arrays["actions"],
            agent_actions=arrays["agent_actions"],
            is_correction=arrays["is_correction"],
        )
        for name in ("iteration", "segment", "step", "env_position", "env_index"):
            getattr(self, name)[indices] = arrays[name]

    def load(self, path: str | pathlib.Path) -> None:
        """Append the labels saved by :meth:`save`."""
        path = pathlib.Path(path)
        if not path.exists():
            raise FileNotFoundError(f"No labeled buffer at {path}")
        self.load_bytes(path.read_bytes(), source=str(path))


logger = logging.getLogger(__name__)


def load_labels(store: LabelSource, model: Any, run_id: str | None = None) -> int:
    """Append the labels of a store to ``model.labeled_buffer`` (labels of one run pretrain another).

    The labels are not linked to transitions of the model's replay buffer, and do not count against its
    ``max_labels``. The store holds the observations the labeler saw, as the env gave them (before any
    ``VecNormalize``: the model normalises them with its own statistics when it samples them); the model must use
    the same wrappers otherwise (frame stack, channel order) as the run that recorded them.

    :param store: where the labels are: a :class:`~sb3_icopro.labels.store.LabelStore`
    :param model: an :class:`~sb3_icopro.ICoPro` model (anything with a ``labeled_buffer``)
    :param run_id: only this run's labels; ``None`` for all
    :return: the number of labels added
    :raises ValueError: when the labels do not fit in the buffer, or their observations are not the model's shape
    """
    buffer = model.labeled_buffer
    groups: dict[tuple[str, int, int], list[StoredLabel]] = {}
    for label in store.labels(run_id):
        groups.setdefault((label.run_id, label.iteration, label.segment_index), []).append(label)
    n_new = sum(len(labels) for labels in groups.values())
    if len(buffer) + n_new > buffer.capacity:
        raise ValueError(f"{n_new} stored labels do not fit in the labeled buffer ({len(buffer)} of {buffer.capacity} used)")
    expected = _observation_shapes(buffer.observations)
    for labels in groups.values():
        got = _observation_shapes(labels[0].observation, batched=False)
        if got != expected:
            raise ValueError(f"{store.path}: stored observations have shape {got}, the model's are {expected}")
        observations: Observation
        if isinstance(expected, dict):
            states = [cast(dict[str, np.ndarray], label.observation) for label in labels]
            observations = {key: np.stack([state[key] for state in states]) for key in expected}
        else:
            observations = np.stack([cast(np.ndarray, label.observation) for label in labels])
        buffer.add(
            observations,
            np.array([label.action for label in labels]),
            agent_actions=np.array([label.agent_action for label in labels]),
            is_correction=np.array([not label.all_good for label in labels]),
            iteration=labels[0].iteration,
            segment=labels[0].segment_index,
            steps=np.array([label.step for label in labels]),
        )
    logger.info("load_labels: %d labels from %s", n_new, store.path)
    return n_new


def _observation_shapes(observations: Observation | Mapping[str, np.ndarray], batched: bool = True) -> Any:
    skip = 1 if batched else 0
    if isinstance(observations, Mapping):
        return {key: tuple(np.shape(value)[skip:]) for key, value in observations.items()}
    return tuple(np.shape(observations)[skip:])
