"""A durable label store: every answer is on disk before the algorithm uses it.

One SQLite file holds the answers of any number of runs. :class:`LabelStore` implements
:class:`~sb3_icopro.labels.types.LabelSink`, so ``ICoPro(..., label_store=LabelStore("labels.sqlite"))`` persists
each batch of answers (one transaction, ``synchronous=FULL``: :meth:`LabelStore.record` returns only once the
batch is on disk) after validation and before the labels enter the labeled buffer.

No pickle: observations are stored as raw bytes with their dtype, shape and a CRC32; discrete actions as integers,
action vectors (Box action spaces) as raw little-endian float64 bytes (corrective ones also as JSON numbers).
A file that is truncated, damaged or not a label store is reported with :class:`LabelStoreCorruptError`, naming
the file, and is never modified; :meth:`LabelStore.salvage` copies what is intact into a new file.

Tables (schema version 3): ``schema`` (the version), ``answers`` (one row per answered query: run, iteration,
segment, the agent's actions over the segment, the corrections, "skipped"/"all_good"/"corrected", labeler name,
time, why the segment was queried: the selector's name and score, NULL where unknown, and ``action_shape``: NULL
for discrete actions, the JSON shape of an action vector for a Box action space), ``labels`` (one row
per label the answer adds: step, agent action, label action, all-good flag), ``observations`` (the labeled state,
per Dict key), ``pending_writes`` (a write that has begun and not yet committed: what is left there by a killed
writer is reported as an interrupted write), and a view ``label_rows`` joining a label with its answer.

Version 2 added the ``answers`` columns ``selection_name`` and ``selection_score`` (query selection); version 3 the
column ``action_shape`` (action vectors). An answer with an ``action_shape`` holds its agent actions
(``agent_actions``: ``(T, *action_shape)`` float64 bytes) and its corrections (JSON ``{"step": [numbers]}``) as
vectors, and so do its labels (``agent_action`` and ``action`` hold a vector's float64 bytes: SQLite keeps a BLOB as
it is in an INTEGER column). An intact store of an earlier version is migrated when it is opened: the columns are
added, NULL for the answers it holds, which read back as before. A store of a later version than this code's is
refused.
"""

from __future__ import annotations

import json
import logging
import os
import pathlib
import sqlite3
import threading
import time
import uuid
import zlib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from sb3_icopro.labels.types import Correction, Observation, Query, is_continuous

if TYPE_CHECKING:
    from sb3_icopro.labelers.salvage import SalvageReport

logger = logging.getLogger(__name__)

SCHEMA_NAME = "sb3_icopro.label_store"
SCHEMA_VERSION = 3
_SQLITE_HEADER = b"SQLite format 3\x00"
_TABLES = ("schema", "answers", "labels", "observations", "pending_writes")

_SCHEMA = """
CREATE TABLE schema (name TEXT PRIMARY KEY, version INTEGER NOT NULL);
CREATE TABLE answers (
    id INTEGER PRIMARY KEY,
    run_id TEXT NOT NULL,
    iteration INTEGER NOT NULL,
    segment_index INTEGER NOT NULL,
    env_index INTEGER NOT NULL,
    agent_actions BLOB NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('corrected', 'all_good', 'skipped')),
    corrections TEXT NOT NULL,
    labeler_name TEXT NOT NULL,
    created_at REAL NOT NULL,
    checksum INTEGER NOT NULL,
    selection_name TEXT,
    selection_score REAL,
    action_shape TEXT,
    UNIQUE (run_id, iteration, segment_index)
);
CREATE TABLE labels (
    id INTEGER PRIMARY KEY,
    answer_id INTEGER NOT NULL REFERENCES answers (id),
    step INTEGER NOT NULL,
    agent_action INTEGER NOT NULL,
    action INTEGER NOT NULL,
    all_good INTEGER NOT NULL,
    checksum INTEGER NOT NULL,
    UNIQUE (answer_id, step)
);
CREATE TABLE observations (
    label_id INTEGER NOT NULL REFERENCES labels (id),
    key TEXT NOT NULL,
    dtype TEXT NOT NULL,
    shape TEXT NOT NULL,
    data BLOB NOT NULL,
    checksum INTEGER NOT NULL,
    PRIMARY KEY (label_id, key)
);
CREATE TABLE pending_writes (
    id INTEGER PRIMARY KEY,
    run_id TEXT NOT NULL,
    pid INTEGER NOT NULL,
    pid_start TEXT,
    started_at REAL NOT NULL,
    query_keys TEXT NOT NULL
);
{label_rows}
"""
_LABEL_ROWS = """CREATE VIEW label_rows AS
    SELECT labels.id AS label_id, answers.run_id, answers.iteration, answers.segment_index, answers.env_index,
           labels.step, labels.agent_action, labels.action, labels.all_good, answers.labeler_name, answers.created_at,
           answers.action_shape
    FROM labels JOIN answers ON labels.answer_id = answers.id;"""
_SCHEMA = _SCHEMA.format(label_rows=_LABEL_ROWS)


# From a schema version to the next, in one transaction; ADD COLUMN puts the columns where _SCHEMA has them (last).
_MIGRATIONS: dict[int, tuple[str, ...]] = {
    1: (
        "ALTER TABLE answers ADD COLUMN selection_name TEXT",
        "ALTER TABLE answers ADD COLUMN selection_score REAL",
    ),
    2: (
        "ALTER TABLE answers ADD COLUMN action_shape TEXT",
        "DROP VIEW label_rows",
        _LABEL_ROWS,
    ),
}

_ANSWER_EXISTS = "SELECT 1 FROM answers WHERE run_id=? AND iteration=? AND segment_index=?"


class LabelStoreError(RuntimeError):
    """A label store cannot be used as asked."""


class LabelStoreCorruptError(LabelStoreError):
    """The file is truncated, damaged, or not a label store. It has not been modified."""


class LabelStoreConflictError(LabelStoreError):
    """A different answer to the same query (run, iteration, segment) is already stored."""


@dataclass(frozen=True)
class StoredAnswer:
    """A labeler's answer to one query, as stored.

    :param run_id: the run that asked
    :param iteration: the query's iteration
    :param segment_index: the query's segment index within its iteration
    :param env_index: the vectorised env that played the segment
    :param agent_actions: (T,) the agent's actions over the segment; ``(T, *action_shape)`` float64 action vectors for
        a Box action space
    :param correction: the answer (its actions float64 vectors for a Box action space)
    :param labeler_name: who answered
    :param created_at: when it was stored (Unix time, seconds)
    :param selection_name: what chose the segment (``Query.selection_name``); ``None`` where unknown
    :param selection_score: its selection score (``Query.selection_score``); ``None`` where it had none
    """

    run_id: str
    iteration: int
    segment_index: int
    env_index: int
    agent_actions: np.ndarray
    correction: Correction
    labeler_name: str
    created_at: float
    selection_name: str | None = None
    selection_score: float | None = None


@dataclass(frozen=True)
class StoredLabel:
    """One label (a state and the action it should get), as stored.

    :param observation: the labeled state, as the labeler saw it (a dict of arrays for Dict spaces)
    :param agent_action: what the agent did there (an integer; a float64 action vector for a Box action space)
    :param action: the label action (the agent's own for an "all good" label; a vector for a Box action space)
    :param all_good: True when the label comes from an "all good" answer
    """

    run_id: str
    iteration: int
    segment_index: int
    env_index: int
    step: int
    observation: Observation
    agent_action: int | np.ndarray
    action: int | np.ndarray
    all_good: bool
    labeler_name: str
    created_at: float


@dataclass(frozen=True)
class InterruptedWrite:
    """A :meth:`LabelStore.record` call whose writer died before committing: none of its answers was stored.

    :param run_id: the run it was writing for
    :param pid: the process that died
    :param started_at: when the write began (Unix time)
    :param query_keys: the (iteration, segment_index) of the queries it was writing
    :param note_id: the note's id in ``pending_writes`` (see :meth:`LabelStore.discard_interrupted_writes`)
    """

    run_id: str
    pid: int
    started_at: float
    query_keys: tuple[tuple[int, int], ...]
    note_id: int


# (file, note id, start) of the interrupted writes this process has warned of: each is reported once, however often
# the file is opened.
_WARNED: set[tuple[str, int, float]] = set()


def _start_time(pid: int) -> str | None:
    """When process ``pid`` started (Linux: clock ticks since boot), so that a reused pid is not taken for it."""
    try:
        stat = pathlib.Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[-1].split()[19]


def _writer_alive(pid: int, started: str | None) -> bool:
    if started is not None and pathlib.Path("/proc/self/stat").exists():
        return _start_time(pid) == started
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def _checksum(*values: Any) -> int:
    """CRC32 of a row's values, so that damage inside a row is found, not only damage to the file's structure."""
    crc = 0
    for value in values:
        crc = zlib.crc32((value if isinstance(value, bytes) else repr(value).encode()) + b"\x1f", crc)
    return crc


def answer_checksum(
    values: Sequence[Any], selection_name: str | None, selection_score: float | None, action_shape: str | None = None
) -> int:
    """The checksum of an ``answers`` row: its columns ``run_id`` ... ``created_at``, then the selection columns
    when either is set, then ``action_shape`` when set (so that the rows of earlier versions keep their checksums)."""
    if action_shape is not None:
        return _checksum(*values, selection_name, selection_score, action_shape)
    if selection_name is None and selection_score is None:
        return _checksum(*values)
    return _checksum(*values, selection_name, selection_score)


VECTOR_DTYPE = "<f8"
"""How action vectors are stored: little-endian float64 (exact for float32 and float64 actions)."""


def _vector_bytes(action: Any) -> bytes:
    return np.asarray(action, dtype=VECTOR_DTYPE).tobytes()


def decode_vectors(data: bytes, shape: Sequence[int]) -> np.ndarray:
    """Action vectors from their stored bytes: ``(N, *shape)`` float64.

    :raises ValueError: when the bytes are not a whole number of vectors of that shape
    """
    return np.frombuffer(data, dtype=VECTOR_DTYPE).reshape(-1, *shape).astype(np.float64)


def _encode_observation(observation: np.ndarray) -> tuple[str, str, bytes]:
    array = np.ascontiguousarray(observation)
    if array.dtype.hasobject:
        raise TypeError(f"Cannot store observations of dtype {array.dtype} (no pickle): use numeric arrays")
    data = array.tobytes()
    return array.dtype.str, json.dumps(list(array.shape)), data


def decode_answer(
    values: Sequence[Any],
    selection_name: str | None = None,
    selection_score: float | None = None,
    action_shape: str | None = None,
) -> StoredAnswer:
    """The answer held by the columns ``run_id`` ... ``created_at``, the selection columns and ``action_shape`` of an
    ``answers`` row.

    :raises ValueError: when the columns do not decode (bad JSON, a length that is not a whole number of actions)
    """
    run_id, iteration, segment_index, env_index, agent_actions, status, corrections, name, created = values
    actions: dict[int, Any]
    if action_shape is None:
        actions = {int(step): int(action) for step, action in json.loads(corrections).items()}
        agent = np.frombuffer(agent_actions, dtype="<i8").astype(np.int64)
    else:
        shape = action_shape_of(action_shape)
        agent = decode_vectors(agent_actions, shape)
        actions = {
            int(step): np.asarray(action, dtype=np.float64).reshape(shape) for step, action in json.loads(corrections).items()
        }
    return StoredAnswer(
        run_id=run_id,
        iteration=iteration,
        segment_index=segment_index,
        env_index=env_index,
        agent_actions=agent,
        correction=Correction(skipped=True) if status == "skipped" else Correction(actions),
        labeler_name=name,
        created_at=created,
        selection_name=selection_name,
        selection_score=None if selection_score is None else float(selection_score),
    )


def action_shape_of(text: str) -> tuple[int, ...]:
    """The shape of an action vector from its ``action_shape`` column (a JSON list of non-negative integers).

    :raises ValueError: when it is not one
    """
    shape = json.loads(text)
    if not isinstance(shape, list) or not shape or not all(type(n) is int and n >= 0 for n in shape):
        raise ValueError(f"action_shape {text!r} is not a JSON list of sizes")
    return tuple(shape)


def decode_array(dtype: str, shape: str, data: bytes) -> np.ndarray:
    """An observation from its stored dtype, JSON shape and raw bytes.

    :raises TypeError, ValueError: when they do not fit together
    """
    return np.frombuffer(data, dtype=np.dtype(dtype)).reshape(json.loads(shape)).copy()


class LabelStore:
    """Answers of labelers, in one SQLite file, appended durably.

    :param path: the store's file; created when missing
    :param run_id: the run that :meth:`record` writes under; ``None`` makes a new one (a random hex id).
        Reuse a run's id to resume it: re-recording an identical answer is a no-op, a different one an error
    :param verify: run SQLite's ``quick_check`` on opening (a scan of the file) to find damage early
    :raises LabelStoreCorruptError: when the file is not an intact label store
    """

    def __init__(self, path: str | pathlib.Path, run_id: str | None = None, verify: bool = True) -> None:
        self.path = pathlib.Path(path)
        self.run_id = run_id if run_id is not None else uuid.uuid4().hex
        if not self.path.exists():
            self._create(self.path)
        self._lock = threading.RLock()
        self._connection = self._open(verify)
        self._warn_of_interrupted_writes()

    # ------------------------------------------------------------------------------------------- opening, checks
    @staticmethod
    def _create(path: pathlib.Path) -> None:
        """Write an empty store under a temporary name, then rename it: a crash leaves no half-made store."""
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
        try:
            connection = sqlite3.connect(tmp, isolation_level=None)
            try:
                connection.execute("PRAGMA synchronous=FULL")
                connection.executescript(f"BEGIN; {_SCHEMA} COMMIT;")
                connection.execute("INSERT INTO schema VALUES (?, ?)", (SCHEMA_NAME, SCHEMA_VERSION))
            finally:
                connection.close()
            with open(tmp, "rb+") as file:
                os.fsync(file.fileno())
            if path.exists():  # another process created it meanwhile: keep theirs
                return
            os.replace(tmp, path)
            directory = os.open(path.parent, os.O_RDONLY)
            try:
                os.fsync(directory)
            finally:
                os.close(directory)
        finally:
            tmp.unlink(missing_ok=True)

    def _corrupt(self, problem: str) -> LabelStoreCorruptError:
        return LabelStoreCorruptError(f"{self.path}: {problem}. The file was left as it is; see LabelStore.salvage")

    def _open(self, verify: bool) -> sqlite3.Connection:
        with open(self.path, "rb") as file:
            header = file.read(100)
        if len(header) < 100 or not header.startswith(_SQLITE_HEADER):
            raise self._corrupt(f"not a label store (not an SQLite database, {self.path.stat().st_size} bytes)")
        # One connection shared by the threads of this process (e.g. learn() in a thread), serialised by _lock.
        connection = sqlite3.connect(self.path, isolation_level=None, timeout=30.0, check_same_thread=False)
        try:
            connection.execute("PRAGMA journal_mode=DELETE")
            connection.execute("PRAGMA synchronous=FULL")
            connection.execute("PRAGMA foreign_keys=ON")
            # Opening rolls back a transaction a killed writer left half-done (SQLite's hot journal).
            page_size = connection.execute("PRAGMA page_size").fetchone()[0]
            page_count = connection.execute("PRAGMA page_count").fetchone()[0]
            actual = self.path.stat().st_size
            if page_size * page_count > actual:
                raise self._corrupt(f"truncated: {actual} bytes, the database needs {page_size * page_count}")
            if verify:
                problems = [row[0] for row in connection.execute("PRAGMA quick_check")]
                if problems != ["ok"]:
                    raise self._corrupt(f"damaged ({'; '.join(problems[:3])})")
            tables = {row[0] for row in connection.execute("SELECT name FROM sqlite_master WHERE type='table'")}
            missing = [table for table in _TABLES if table not in tables]
            if missing:
                raise self._corrupt(f"not a label store (missing tables {missing})")
            version = connection.execute("SELECT version FROM schema WHERE name=?", (SCHEMA_NAME,)).fetchone()
            if version is None:
                raise self._corrupt("not a label store (no schema version)")
            if version[0] in _MIGRATIONS:
                self._migrate(connection)
            elif version[0] != SCHEMA_VERSION:
                connection.close()
                raise LabelStoreError(
                    f"{self.path}: label store schema version {version[0]}, this version of sb3-icopro reads {SCHEMA_VERSION}"
                )
        except (sqlite3.DatabaseError, UnicodeDecodeError) as error:
            connection.close()
            raise self._corrupt(f"damaged or not a label store ({error})") from error
        except LabelStoreError:
            connection.close()
            raise
        return connection

    def _migrate(self, connection: sqlite3.Connection) -> None:
        """Bring a store of an older schema version to :data:`SCHEMA_VERSION`, in one transaction."""
        try:
            connection.execute("BEGIN IMMEDIATE")
            # Read again inside the transaction: another process may have migrated the file meanwhile.
            version = connection.execute("SELECT version FROM schema WHERE name=?", (SCHEMA_NAME,)).fetchone()[0]
            migrated_from = version
            while version in _MIGRATIONS:
                for statement in _MIGRATIONS[version]:
                    connection.execute(statement)
                version += 1
                connection.execute("UPDATE schema SET version=? WHERE name=?", (version, SCHEMA_NAME))
            connection.execute("COMMIT")
        except sqlite3.OperationalError as error:
            if connection.in_transaction:
                connection.execute("ROLLBACK")
            raise LabelStoreError(
                f"{self.path}: this label store must be migrated to schema version {SCHEMA_VERSION} and could not be "
                f"({error}); open it once where it can be written"
            ) from error
        if version != SCHEMA_VERSION:
            raise LabelStoreError(
                f"{self.path}: label store schema version {version}, this version of sb3-icopro reads {SCHEMA_VERSION}"
            )
        if migrated_from != version:
            logger.info("%s: label store migrated from schema version %d to %d", self.path, migrated_from, version)

    def close(self) -> None:
        """Close the file (answers already recorded are on disk)."""
        self._connection.close()

    def __enter__(self) -> LabelStore:
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"LabelStore({str(self.path)!r}, run_id={self.run_id!r})"

    def _rows(self, sql: str, parameters: Sequence[Any] = ()) -> list[tuple[Any, ...]]:
        try:
            with self._lock:
                return self._connection.execute(sql, parameters).fetchall()
        except (sqlite3.DatabaseError, UnicodeDecodeError) as error:
            raise self._corrupt(f"damaged ({error})") from error

    def _row(self, sql: str, parameters: Sequence[Any] = ()) -> tuple[Any, ...] | None:
        rows = self._rows(sql, parameters)
        return rows[0] if rows else None

    def _count(self, sql: str, parameters: Sequence[Any] = ()) -> int:
        row = self._row(sql, parameters)
        return int(row[0]) if row is not None else 0

    # --------------------------------------------------------------------------------------------------- writing
    def record(self, queries: Sequence[Query], corrections: Sequence[Correction], labeler_name: str) -> None:
        """Store the answers to ``queries`` in one transaction; return once it is on disk.

        :param queries: the queries that were asked
        :param corrections: one (validated) answer per query
        :param labeler_name: who answered
        :raises LabelStoreConflictError: when this run already holds a different answer to one of the queries
            (then nothing of the batch is stored)
        """
        if len(queries) != len(corrections):
            raise ValueError(f"{len(queries)} queries but {len(corrections)} answers")
        if not queries:
            return
        keys = json.dumps([list(query.key) for query in queries])
        with self._lock:
            self._record_locked(queries, corrections, labeler_name, keys)

    def _record_locked(
        self, queries: Sequence[Query], corrections: Sequence[Correction], labeler_name: str, keys: str
    ) -> None:
        connection = self._connection
        try:
            # The intent is committed first, so a writer killed mid-batch leaves a trace that is reported.
            pending = connection.execute(
                "INSERT INTO pending_writes (run_id, pid, pid_start, started_at, query_keys) VALUES (?, ?, ?, ?, ?)",
                (self.run_id, os.getpid(), _start_time(os.getpid()), time.time(), keys),
            ).lastrowid
            connection.execute("BEGIN IMMEDIATE")
            try:
                now = time.time()
                for query, correction in zip(queries, corrections, strict=True):
                    self._insert_answer(query, correction, labeler_name, now)
                connection.execute("DELETE FROM pending_writes WHERE id=?", (pending,))
                self._clear_resolved_notes()
                connection.execute("COMMIT")
            except BaseException:
                if connection.in_transaction:  # a failed COMMIT may have rolled back already
                    connection.execute("ROLLBACK")
                connection.execute("DELETE FROM pending_writes WHERE id=?", (pending,))
                raise
        except sqlite3.DatabaseError as error:
            raise self._corrupt(f"could not write ({error})") from error

    def _insert_answer(self, query: Query, correction: Correction, labeler_name: str, now: float) -> None:
        status = "skipped" if correction.skipped else "all_good" if correction.all_good else "corrected"
        action_shape: str | None
        encode: Any
        if is_continuous(query):
            action_shape = json.dumps(list(np.shape(query.actions)[1:]))
            agent_actions = _vector_bytes(query.actions)
            actions: dict[int, Any] = {
                int(step): np.asarray(action, dtype=np.float64) for step, action in sorted(correction.actions.items())
            }
            corrections_json = json.dumps({step: action.ravel().tolist() for step, action in actions.items()})
            encode = _vector_bytes
        else:
            action_shape = None
            agent_actions = np.asarray(query.actions, dtype="<i8").tobytes()
            actions = {int(step): int(action) for step, action in sorted(correction.actions.items())}
            corrections_json = json.dumps(actions)
            encode = int
        existing = self._connection.execute(
            "SELECT agent_actions, status, corrections, action_shape FROM answers "
            "WHERE run_id=? AND iteration=? AND segment_index=?",
            (self.run_id, query.iteration, query.segment_index),
        ).fetchone()
        if existing is not None:
            if tuple(existing) == (agent_actions, status, corrections_json, action_shape):
                return  # the same answer again (a resumed run): stored once
            raise LabelStoreConflictError(
                f"{self.path}: run {self.run_id!r} already holds a different answer to iteration {query.iteration}, "
                f"segment {query.segment_index}; record a replayed run under a new run_id"
            )
        answer = (
            self.run_id,
            query.iteration,
            query.segment_index,
            query.env_index,
            agent_actions,
            status,
            corrections_json,
            labeler_name,
            now,
        )
        # + 0.0 turns -0.0, which SQLite reads back as 0.0, into 0.0 before it is checksummed.
        score = None if query.selection_score is None else float(query.selection_score) + 0.0
        selection = (query.selection_name, score)
        answer_id = self._connection.execute(
            "INSERT INTO answers (run_id, iteration, segment_index, env_index, agent_actions, status, corrections, "
            "labeler_name, created_at, checksum, selection_name, selection_score, action_shape) "
            "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (*answer, answer_checksum(answer, *selection, action_shape), *selection, action_shape),
        ).lastrowid
        if status == "skipped":
            return
        steps = range(len(query)) if status == "all_good" else sorted(actions)
        observations = query.observations
        items = list(observations.items()) if isinstance(observations, dict) else [("", observations)]
        for step in steps:
            agent_action = encode(query.actions[step])
            action = encode(actions[step]) if step in actions else agent_action
            label = (answer_id, step, agent_action, action, int(status == "all_good"))
            label_id = self._connection.execute(
                "INSERT INTO labels (answer_id, step, agent_action, action, all_good, checksum) VALUES (?, ?, ?, ?, ?, ?)",
                (*label, _checksum(*label)),
            ).lastrowid
            for key, array in items:
                observation = (label_id, key, *_encode_observation(np.asarray(array[step])))
                self._connection.execute(
                    "INSERT INTO observations (label_id, key, dtype, shape, data, checksum) VALUES (?, ?, ?, ?, ?, ?)",
                    (*observation, _checksum(*observation)),
                )

    # --------------------------------------------------------------------------------------------------- reading
    def runs(self) -> list[str]:
        """The run ids that hold answers, oldest first."""
        rows = self._rows("SELECT run_id FROM answers GROUP BY run_id ORDER BY MIN(id)")
        return [row[0] for row in rows]

    def __len__(self) -> int:
        """Number of labels stored, all runs together."""
        return self._count("SELECT COUNT(*) FROM labels")

    def n_answers(self, run_id: str | None = None) -> int:
        """Number of answers (queries answered, skipped ones included), of one run or all."""
        if run_id is None:
            return self._count("SELECT COUNT(*) FROM answers")
        return self._count("SELECT COUNT(*) FROM answers WHERE run_id=?", (run_id,))

    _ANSWER_COLUMNS = (
        "run_id, iteration, segment_index, env_index, agent_actions, status, corrections, labeler_name, created_at, "
        "checksum, selection_name, selection_score, action_shape, id"
    )

    def _answer_from_row(self, row: Sequence[Any]) -> StoredAnswer:
        *values, checksum, selection_name, selection_score, action_shape, answer_id = row
        where = f"answer {answer_id} (iteration {values[1]}, segment {values[2]})"
        if answer_checksum(values, selection_name, selection_score, action_shape) != checksum:
            raise self._corrupt(f"{where} fails its checksum")
        try:
            return decode_answer(values, selection_name, selection_score, action_shape)
        except ValueError as error:
            raise self._corrupt(f"{where} cannot be decoded ({error})") from error

    def answer(self, run_id: str, iteration: int, segment_index: int) -> StoredAnswer | None:
        """The stored answer to the query (``iteration``, ``segment_index``) of run ``run_id``, or ``None``."""
        row = self._row(
            f"SELECT {self._ANSWER_COLUMNS} FROM answers WHERE run_id=? AND iteration=? AND segment_index=?",
            (run_id, iteration, segment_index),
        )
        return None if row is None else self._answer_from_row(row)

    def answers(self, run_id: str | None = None) -> Iterator[StoredAnswer]:
        """Every stored answer (of one run, or all), in the order they were recorded."""
        where, parameters = ("WHERE run_id=?", (run_id,)) if run_id is not None else ("", ())
        rows = self._rows(f"SELECT {self._ANSWER_COLUMNS} FROM answers {where} ORDER BY id", parameters)
        for row in rows:
            yield self._answer_from_row(row)

    def labels(self, run_id: str | None = None) -> Iterator[StoredLabel]:
        """Every stored label (of one run, or all), in the order they were recorded, with its observation."""
        where, parameters = ("WHERE answers.run_id=?", (run_id,)) if run_id is not None else ("", ())
        label_ids = self._rows(
            f"SELECT labels.id FROM labels JOIN answers ON labels.answer_id = answers.id {where} ORDER BY labels.id",
            parameters,
        )
        for (label_id,) in label_ids:
            yield self._label(label_id)

    def _label(self, label_id: int) -> StoredLabel:
        label = self._row(
            "SELECT answer_id, step, agent_action, action, all_good, checksum FROM labels WHERE id=?", (label_id,)
        )
        if label is None or _checksum(*label[:-1]) != label[-1]:
            raise self._corrupt(f"label {label_id} {'is gone' if label is None else 'fails its checksum'}")
        answer_id, step, agent_action, action, all_good, _ = label
        answer_row = self._row(f"SELECT {self._ANSWER_COLUMNS} FROM answers WHERE id=?", (answer_id,))
        if answer_row is None:
            raise self._corrupt(f"label {label_id} has lost its answer")
        answer = self._answer_from_row(answer_row)
        observation_rows = self._rows(
            "SELECT label_id, key, dtype, shape, data, checksum FROM observations WHERE label_id=? ORDER BY key", (label_id,)
        )
        if not observation_rows:
            raise self._corrupt(f"label {label_id} has lost its observation")
        observations: dict[str, np.ndarray] = {}
        for *values, checksum in observation_rows:
            if _checksum(*values) != checksum:
                raise self._corrupt(f"the observation of label {label_id} fails its checksum")
            _, key, dtype, shape, data = values
            try:
                observations[key] = decode_array(dtype, shape, data)
            except (TypeError, ValueError) as error:
                raise self._corrupt(f"the observation of label {label_id} cannot be decoded ({error})") from error
        if answer.agent_actions.ndim > 1:  # action vectors
            try:
                agent_action, action = (
                    decode_vectors(data, answer.agent_actions.shape[1:])[0] for data in (agent_action, action)
                )
            except (TypeError, ValueError, IndexError) as error:
                raise self._corrupt(f"the actions of label {label_id} cannot be decoded ({error})") from error
        return StoredLabel(
            run_id=answer.run_id,
            iteration=answer.iteration,
            segment_index=answer.segment_index,
            env_index=answer.env_index,
            step=step,
            observation=observations[""] if list(observations) == [""] else observations,
            agent_action=agent_action,
            action=action,
            all_good=bool(all_good),
            labeler_name=answer.labeler_name,
            created_at=answer.created_at,
        )

    # ------------------------------------------------------------------------------------- interrupted writes
    def _notes(self) -> list[InterruptedWrite]:
        """The notes of writers that died before committing (a write in progress elsewhere is not one)."""
        rows = self._rows("SELECT id, run_id, pid, pid_start, started_at, query_keys FROM pending_writes ORDER BY id")
        return [
            InterruptedWrite(run_id, pid, started_at, tuple((int(i), int(s)) for i, s in json.loads(keys)), note_id)
            for note_id, run_id, pid, pid_start, started_at, keys in rows
            if not _writer_alive(pid, pid_start)
        ]

    def _is_resolved(self, write: InterruptedWrite) -> bool:
        """Every query of the write has been stored since (a resumed run asked it again)."""
        return all(self._row(_ANSWER_EXISTS, (write.run_id, *key)) is not None for key in write.query_keys)

    def interrupted_writes(self) -> list[InterruptedWrite]:
        """Writes begun by a process that died before committing them, whose queries are still not all stored.

        A note is cleared by the :meth:`record` that stores the last of its queries, or by
        :meth:`discard_interrupted_writes`.
        """
        return [write for write in self._notes() if not self._is_resolved(write)]

    def discard_interrupted_writes(self, writes: Sequence[InterruptedWrite] | None = None) -> int:
        """Delete the notes of interrupted writes (all of them, or ``writes``); the answers stored are untouched.

        :param writes: the notes to discard, as :meth:`interrupted_writes` lists them; ``None`` for all
        :return: how many notes were deleted
        """
        dead = {write.note_id for write in self._notes()}
        wanted = dead if writes is None else {write.note_id for write in writes} & dead
        with self._lock:
            try:
                deleted = sum(
                    self._connection.execute("DELETE FROM pending_writes WHERE id=?", (note_id,)).rowcount
                    for note_id in sorted(wanted)
                )
            except sqlite3.DatabaseError as error:
                raise self._corrupt(f"could not write ({error})") from error
        return deleted

    def _clear_resolved_notes(self) -> None:
        """Inside :meth:`record`'s transaction: delete the notes whose queries are now all stored."""
        for write in self._notes():
            if self._is_resolved(write):
                self._connection.execute("DELETE FROM pending_writes WHERE id=?", (write.note_id,))

    def _warn_of_interrupted_writes(self) -> None:
        """One warning, with a count, for the interrupted writes this process has not warned of yet."""
        interrupted = self.interrupted_writes()
        where = str(self.path.resolve())
        seen = {(where, write.note_id, write.started_at): write for write in interrupted}  # note ids are reused
        new = [key for key in seen if key not in _WARNED]
        _WARNED.update(seen)
        if new:
            queries = sorted({(write.run_id, *key) for write in interrupted for key in write.query_keys})
            logger.warning(
                "%s: %d label write(s) were interrupted before committing; their %d queries hold no answer (first: %s). "
                "A resumed run that stores them clears the notes; LabelStore.interrupted_writes() lists them, "
                "discard_interrupted_writes() deletes them",
                self.path,
                len(interrupted),
                len(queries),
                queries[:3],
            )

    # -------------------------------------------------------------------------------------------------- salvage
    @classmethod
    def salvage(cls, source: str | pathlib.Path, destination: str | pathlib.Path) -> SalvageReport:
        """Copy every answer of a damaged or truncated store that is intact (with all its labels) into a new store.

        The file is read page by page (:mod:`sb3_icopro.labelers.salvage`), so a file cut at any byte gives back
        every answer whose rows lie in its whole pages. ``source`` is only read. Run ids, labeler names and
        observations are kept; times become the salvage's.

        :return: what was copied, what was dropped (a count, and the queries to ask again)
        :raises FileExistsError: when ``destination`` exists
        :raises LabelStoreCorruptError: when ``source`` is not an SQLite file at all
        """
        from sb3_icopro.labelers.salvage import salvage_store

        return salvage_store(source, destination)


def load_labels(store: LabelStore, model: Any, run_id: str | None = None) -> int:
    """Append the labels of a store to ``model.labeled_buffer`` (labels of one run pretrain another).

    The labels are not linked to transitions of the model's replay buffer, and do not count against its
    ``max_labels``. The store holds the observations the labeler saw, as the env gave them (before any
    ``VecNormalize``: the model normalises them with its own statistics when it samples them); the model must use
    the same wrappers otherwise (frame stack, channel order) as the run that recorded them. Stores written by
    sb3-icopro 0.1.0 from runs with ``VecNormalize`` hold normalised observations instead.

    :param store: where the labels are
    :param model: an :class:`~sb3_icopro.ICoPro` model (anything with a ``labeled_buffer``)
    :param run_id: only this run's labels; ``None`` for all
    :return: the number of labels added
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
        if isinstance(labels[0].observation, dict):
            observations = {key: np.stack([label.observation[key] for label in labels]) for key in expected}  # type: ignore[index]
        else:
            observations = np.stack([label.observation for label in labels])  # type: ignore[misc]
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
