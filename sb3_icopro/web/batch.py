"""The batch of queries a person is asked to answer, in memory and on disk.

On disk a batch is a folder (``<run_dir>/pending``) that a standalone server or a restarted run can serve::

    batch.json          format, batch id, run id, iteration, action names, the bounds of a Box action space
                        (``action_low``, ``action_high``; absent or null for a discrete one), and per query its actions
                        (integers, or lists of numbers for a Box), rewards, buffer positions, observation layout and
                        why it was chosen (selector name and score)
    observations.npz    the queried observations (numeric arrays, read back with allow_pickle=False)
    frames/<segment>_<step>.png

It is written under a temporary name and renamed into place, so a reader sees a whole batch or none. Nothing in
it is pickled or evaluated.
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_icopro.labels.types import Action, Query, is_continuous
from sb3_icopro.web.frames import encode_png

BATCH_FORMAT = "sb3_icopro.web.batch/1"
BATCH_FILE = "batch.json"
OBSERVATIONS_FILE = "observations.npz"
FRAMES_DIR = "frames"


class BatchFormatError(ValueError):
    """A pending-batch folder is damaged or was written by something else."""


def action_names_for(query: Query, n_actions: int, names: Sequence[str] | None = None) -> list[str]:
    """The names the page shows: ``names`` when given, else the query's (the env's: Atari meanings, highway
    meta-actions, CartPole's "push left" / "push right"), else ``action k``."""
    chosen = list(names) if names else list(query.action_names) if query.action_names else []
    return [str(chosen[k]) if k < len(chosen) else f"action {k}" for k in range(n_actions)]


@dataclass
class PendingBatch:
    """The queries of one ``label()`` call, with their frames as PNG.

    :param batch_id: a random id; frame URLs carry it, so a browser never shows a frame of another batch
    :param run_id: the run (label-store run id) that asked
    :param iteration: the ICoPro iteration of the queries
    :param n_actions: size of the discrete action space; for a Box action space, the number of its dimensions
    :param action_names: one name per action (per dimension, for a Box action space)
    :param queries: the queries, observations included (answers are recorded with them)
    :param created_at: when the batch was published (Unix time)
    :param deadline: when unanswered queries are skipped (Unix time), ``None`` to wait for ever
    :param pid: the process that asked (a standalone server reports whether it still runs)
    :param frames_dir: where PNGs are read from when not held in memory
    :param action_low: for a Box action space (one-dimensional), its lower bound per dimension; ``None`` for a
        discrete one
    :param action_high: its upper bound per dimension
    """

    batch_id: str
    run_id: str
    iteration: int
    n_actions: int
    action_names: list[str]
    queries: list[Query]
    created_at: float
    deadline: float | None = None
    pid: int = field(default_factory=os.getpid)
    frames_dir: pathlib.Path | None = None
    action_low: list[float] | None = None
    action_high: list[float] | None = None
    _png: dict[tuple[int, int], bytes] = field(default_factory=dict, repr=False)

    @classmethod
    def from_queries(
        cls,
        queries: Sequence[Query],
        run_id: str,
        n_actions: int,
        timeout: float | None = None,
        action_names: Sequence[str] | None = None,
        action_space: spaces.Box | None = None,
    ) -> PendingBatch:
        """Build a batch from the labeler's queries, encoding every frame as PNG once.

        :param queries: the queries (all of one iteration)
        :param run_id: the run that asks
        :param n_actions: size of the discrete action space (not used with ``action_space``)
        :param timeout: seconds until unanswered queries are skipped, ``None`` for no limit
        :param action_names: the names to show, instead of the queries' own
        :param action_space: the Box action space of queries of action vectors (one-dimensional, bounded)
        """
        if not queries:
            raise ValueError("A batch needs at least one query")
        low = high = None
        if action_space is not None:
            if not (isinstance(action_space, spaces.Box) and len(action_space.shape) == 1 and action_space.is_bounded()):
                raise ValueError(f"The web page shows a bounded one-dimensional Box action space, not {action_space}")
            n_actions = action_space.shape[0]
            low, high = action_space.low.astype(float).tolist(), action_space.high.astype(float).tolist()
            wrong = [query.key for query in queries if np.shape(query.actions)[1:] != action_space.shape]
            if wrong:
                raise ValueError(f"Queries {wrong} do not hold action vectors of shape {action_space.shape}")
        elif any(is_continuous(query) for query in queries):
            raise ValueError("Queries of action vectors need their Box action space: pass action_space=env.action_space")
        keys = [query.key for query in queries]
        if len(set(keys)) != len(keys):
            raise ValueError(f"Queries must have distinct (iteration, segment_index), got {keys}")
        png = {}
        for query in queries:
            for step, frame in enumerate(query.frames or []):
                png[(query.segment_index, step)] = encode_png(frame)
        now = time.time()
        return cls(
            batch_id=uuid.uuid4().hex,
            run_id=run_id,
            iteration=int(queries[0].iteration),
            n_actions=n_actions,
            action_names=action_names_for(queries[0], n_actions, action_names),
            queries=list(queries),
            created_at=now,
            deadline=None if timeout is None else now + timeout,
            action_low=low,
            action_high=high,
            _png=png,
        )

    # ------------------------------------------------------------------------------------------------- reading
    @property
    def continuous(self) -> bool:
        """Whether the actions are vectors of a Box action space."""
        return self.action_low is not None

    @property
    def action_space(self) -> spaces.Discrete | spaces.Box:
        """The action space answers are validated against: ``Discrete(n_actions)``, or the Box of the bounds."""
        if self.action_low is None or self.action_high is None:
            return spaces.Discrete(self.n_actions)
        return spaces.Box(np.array(self.action_low), np.array(self.action_high), dtype=np.float64)

    def action_space_json(self) -> dict[str, Any]:
        """The action space, for the page: ``{"kind": "discrete", "n": ...}`` or ``{"kind": "box", "low", "high"}``."""
        if self.action_low is None:
            return {"kind": "discrete", "n": self.n_actions}
        return {"kind": "box", "low": self.action_low, "high": self.action_high}

    def action_name(self, action: Action) -> str:
        """The name the page shows for ``action`` (for a vector: each dimension's name and value)."""
        if self.continuous:
            values = np.asarray(action, dtype=np.float64).reshape(-1)
            return ", ".join(f"{self.action_names[k]} {value:.3g}" for k, value in enumerate(values))
        index = int(action)  # type: ignore[arg-type]
        return self.action_names[index] if 0 <= index < len(self.action_names) else f"action {index}"

    def query(self, iteration: int, segment_index: int) -> Query | None:
        """The query with this key, or ``None``."""
        for query in self.queries:
            if query.key == (iteration, segment_index):
                return query
        return None

    def has_frames(self, query: Query) -> bool:
        return (query.segment_index, 0) in self._png or (
            self.frames_dir is not None and (self.frames_dir / _frame_name(query.segment_index, 0)).is_file()
        )

    def frame_png(self, segment_index: int, step: int) -> bytes | None:
        """The PNG of a frame, or ``None`` when the batch has no such frame."""
        data = self._png.get((segment_index, step))
        if data is None and self.frames_dir is not None:
            path = self.frames_dir / _frame_name(segment_index, step)
            if path.is_file():
                data = path.read_bytes()
        return data

    # ------------------------------------------------------------------------------------------------ on disk
    def save(self, directory: str | pathlib.Path) -> None:
        """Write the batch to ``directory``, replacing what is there in one rename."""
        directory = pathlib.Path(directory)
        directory.parent.mkdir(parents=True, exist_ok=True)
        tmp = directory.with_name(f".{directory.name}.{uuid.uuid4().hex[:8]}.tmp")
        (tmp / FRAMES_DIR).mkdir(parents=True)
        try:
            arrays: dict[str, np.ndarray] = {}
            entries = []
            for index, query in enumerate(self.queries):
                observations = query.observations
                keys = sorted(observations) if isinstance(observations, dict) else None
                if keys is None:
                    arrays[f"q{index}"] = np.asarray(observations)
                else:
                    for key_index, key in enumerate(keys):
                        arrays[f"q{index}_{key_index}"] = np.asarray(observations[key])  # type: ignore[index]
                entries.append(
                    {
                        "segment_index": int(query.segment_index),
                        "env_index": int(query.env_index),
                        "actions": [action_json(action) for action in query.actions],
                        "rewards": [float(reward) for reward in query.rewards],
                        "buffer_positions": [int(position) for position in query.buffer_positions],
                        "observation_keys": keys,
                        "selection_name": query.selection_name,
                        "selection_score": None if query.selection_score is None else float(query.selection_score),
                    }
                )
            for array in arrays.values():
                if array.dtype.hasobject:
                    raise TypeError(f"Cannot save observations of dtype {array.dtype} (no pickle)")
            np.savez_compressed(tmp / OBSERVATIONS_FILE, **arrays)  # type: ignore[arg-type]
            for (segment_index, step), data in self._png.items():
                (tmp / FRAMES_DIR / _frame_name(segment_index, step)).write_bytes(data)
            meta = {
                "format": BATCH_FORMAT,
                "batch_id": self.batch_id,
                "run_id": self.run_id,
                "iteration": self.iteration,
                "n_actions": self.n_actions,
                "action_names": self.action_names,
                "action_low": self.action_low,
                "action_high": self.action_high,
                "created_at": self.created_at,
                "deadline": self.deadline,
                "pid": self.pid,
                "queries": entries,
            }
            (tmp / BATCH_FILE).write_text(json.dumps(meta, indent=1))
            remove_batch(directory)
            os.replace(tmp, directory)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)

    @classmethod
    def load(cls, directory: str | pathlib.Path) -> PendingBatch:
        """Read a batch written by :meth:`save`; frames stay on disk and are read when asked for.

        :raises BatchFormatError: when the folder is not a whole batch of this format
        """
        directory = pathlib.Path(directory)
        try:
            meta = json.loads((directory / BATCH_FILE).read_text())
        except (OSError, ValueError) as error:
            raise BatchFormatError(f"{directory}: no readable {BATCH_FILE} ({error})") from error
        if not isinstance(meta, dict) or meta.get("format") != BATCH_FORMAT:
            raise BatchFormatError(f"{directory}/{BATCH_FILE} is not a {BATCH_FORMAT} batch")
        try:
            with np.load(directory / OBSERVATIONS_FILE, allow_pickle=False) as archive:
                arrays = {name: archive[name] for name in archive.files}
            queries = [_query_from_entry(meta, index, entry, arrays) for index, entry in enumerate(meta["queries"])]
            low, high = meta.get("action_low"), meta.get("action_high")  # absent from batches of discrete actions
            bounds = [len(bound) for bound in (low, high) if bound is not None]
            if bounds and bounds != [int(meta["n_actions"])] * 2:
                raise ValueError(
                    f"action_low {low} and action_high {high} are not the bounds of {meta['n_actions']} dimensions"
                )
            return cls(
                batch_id=str(meta["batch_id"]),
                run_id=str(meta["run_id"]),
                iteration=int(meta["iteration"]),
                n_actions=int(meta["n_actions"]),
                action_names=[str(name) for name in meta["action_names"]],
                queries=queries,
                created_at=float(meta["created_at"]),
                deadline=None if meta.get("deadline") is None else float(meta["deadline"]),
                pid=int(meta.get("pid", -1)),
                frames_dir=directory / FRAMES_DIR,
                action_low=None if low is None else [float(value) for value in low],
                action_high=None if high is None else [float(value) for value in high],
            )
        except (OSError, KeyError, TypeError, ValueError) as error:
            raise BatchFormatError(f"{directory}: damaged batch ({type(error).__name__}: {error})") from error

    @staticmethod
    def read_id(directory: str | pathlib.Path) -> str | None:
        """The id of the batch in ``directory`` (cheap: reads only ``batch.json``), ``None`` when there is none."""
        try:
            meta = json.loads((pathlib.Path(directory) / BATCH_FILE).read_text())
        except (OSError, ValueError):
            return None
        return str(meta.get("batch_id")) if isinstance(meta, dict) else None


def remove_batch(directory: str | pathlib.Path) -> None:
    """Delete a batch folder (rename first, so no reader sees half of it)."""
    directory = pathlib.Path(directory)
    if not directory.exists():
        return
    trash = directory.with_name(f".{directory.name}.{uuid.uuid4().hex[:8]}.old")
    os.replace(directory, trash)
    shutil.rmtree(trash, ignore_errors=True)


def action_json(action: Any) -> int | list[float]:
    """An action as JSON: an integer, or a list of numbers for an action vector."""
    if np.ndim(action) == 0:
        return int(action)
    return [float(value) for value in np.asarray(action, dtype=np.float64).reshape(-1)]


def _frame_name(segment_index: int, step: int) -> str:
    return f"{int(segment_index)}_{int(step)}.png"


def _query_from_entry(meta: dict[str, Any], index: int, entry: dict[str, Any], arrays: dict[str, np.ndarray]) -> Query:
    keys = entry.get("observation_keys")
    observations: np.ndarray | dict[str, np.ndarray]
    if keys is None:
        observations = arrays[f"q{index}"]
    else:
        observations = {str(key): arrays[f"q{index}_{key_index}"] for key_index, key in enumerate(keys)}
    length = len(entry["actions"])
    actions: np.ndarray
    if meta.get("action_low") is None:
        actions = np.array([int(action) for action in entry["actions"]], dtype=np.int64)
    else:
        actions = np.array(entry["actions"], dtype=np.float64).reshape(length, int(meta["n_actions"]))
    return Query(
        observations=observations,
        actions=actions,
        rewards=np.array([float(reward) for reward in entry["rewards"]], dtype=np.float32),
        infos=[{} for _ in range(length)],
        iteration=int(meta["iteration"]),
        segment_index=int(entry["segment_index"]),
        buffer_positions=np.array([int(position) for position in entry["buffer_positions"]], dtype=np.int64),
        env_index=int(entry["env_index"]),
        action_names=[str(name) for name in meta["action_names"]],
        # Absent from batches written before query selection.
        selection_name=None if entry.get("selection_name") is None else str(entry["selection_name"]),
        selection_score=None if entry.get("selection_score") is None else float(entry["selection_score"]),
    )
