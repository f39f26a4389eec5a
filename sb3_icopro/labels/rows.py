"""The row format of a label store: its tables and their migrations, each row's checksum, and how answers, labels
and observations are encoded in the rows.

No pickle: observations are stored as raw bytes with their dtype, JSON shape and a CRC32; discrete actions as
integers, action vectors (Box action spaces) as raw little-endian float64 bytes (corrective ones also as JSON numbers).

Tables (schema version :data:`SCHEMA_VERSION`): ``schema`` (the version), ``answers`` (one row per answered query:
run, iteration, segment, the agent's actions over the segment, the corrections, "skipped"/"all_good"/"corrected",
labeler name, time, why the segment was queried: the selector's name and score, NULL where unknown, and
``action_shape``: NULL for discrete actions, the JSON shape of an action vector for a Box action space), ``labels``
(one row per label the answer adds: step, agent action, label action, all-good flag), ``observations`` (the labeled
state, per Dict key), ``pending_writes`` (writes begun and not yet committed, see :mod:`sb3_icopro.labels.writers`),
and a view ``label_rows`` joining a label with its answer.

An answer with an ``action_shape`` holds its agent actions (``agent_actions``: ``(T, *action_shape)`` float64 bytes)
and its corrections (JSON ``{"step": [numbers]}``) as vectors, and so do its labels (``agent_action`` and ``action``
hold a vector's float64 bytes: SQLite keeps a BLOB as it is in an INTEGER column). A store of an earlier schema
version is brought to this one by :data:`MIGRATIONS`; the rows it already holds keep their checksums.
"""

from __future__ import annotations

import functools
import json
import re
import sqlite3
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sb3_icopro.labels.types import Correction, Query, StoredAnswer, is_continuous

SCHEMA_NAME = "sb3_icopro.label_store"
"""The name the ``schema`` table gives a label store."""
SCHEMA_VERSION = 3
"""The schema version this code writes (and reads, once an earlier one is migrated)."""
SQLITE_HEADER = b"SQLite format 3\x00"
TABLES = ("schema", "answers", "labels", "observations", "pending_writes")
"""The tables a label store has."""

LABEL_ROWS = """CREATE VIEW label_rows AS
    SELECT labels.id AS label_id, answers.run_id, answers.iteration, answers.segment_index, answers.env_index,
           labels.step, labels.agent_action, labels.action, labels.all_good, answers.labeler_name, answers.created_at,
           answers.action_shape
    FROM labels JOIN answers ON labels.answer_id = answers.id;"""

SCHEMA = f"""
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
{LABEL_ROWS}
"""
"""The tables of a new store (the statements that make them)."""

MIGRATIONS: dict[int, tuple[str, ...]] = {
    1: (
        "ALTER TABLE answers ADD COLUMN selection_name TEXT",
        "ALTER TABLE answers ADD COLUMN selection_score REAL",
    ),
    2: (
        "ALTER TABLE answers ADD COLUMN action_shape TEXT",
        "DROP VIEW label_rows",
        LABEL_ROWS,
    ),
}
"""The statements that take a store from a schema version to the next (run in one transaction); ADD COLUMN puts the
columns where :data:`SCHEMA` has them (last)."""

VECTOR_COLUMNS = {"labels": ("agent_action", "action")}
"""Columns declared INTEGER that hold an action vector's bytes in the rows of an answer of action vectors."""

VECTOR_DTYPE = "<f8"
"""How action vectors are stored: little-endian float64 (exact for float32 and float64 actions)."""


def create_tables(connection: sqlite3.Connection) -> None:
    """Make the tables of a new store in the empty database of ``connection`` (in one transaction)."""
    connection.executescript(f"BEGIN; {SCHEMA} COMMIT;")
    connection.execute("INSERT INTO schema VALUES (?, ?)", (SCHEMA_NAME, SCHEMA_VERSION))


def schema_version(connection: sqlite3.Connection) -> int | None:
    """The store's schema version; ``None`` where its ``schema`` table does not name one."""
    row = connection.execute("SELECT version FROM schema WHERE name=?", (SCHEMA_NAME,)).fetchone()
    return None if row is None else row[0]


def migrate(connection: sqlite3.Connection) -> tuple[int, int]:
    """Bring a store of an earlier schema version through :data:`MIGRATIONS`, in one transaction.

    :return: (the version it had, the version it has)
    :raises sqlite3.OperationalError: when it cannot be written (nothing is changed)
    """
    try:
        connection.execute("BEGIN IMMEDIATE")
        # Read again inside the transaction: another process may have migrated the file meanwhile.
        version = first = connection.execute("SELECT version FROM schema WHERE name=?", (SCHEMA_NAME,)).fetchone()[0]
        while version in MIGRATIONS:
            for statement in MIGRATIONS[version]:
                connection.execute(statement)
            version += 1
            connection.execute("UPDATE schema SET version=? WHERE name=?", (version, SCHEMA_NAME))
        connection.execute("COMMIT")
    except sqlite3.OperationalError:
        if connection.in_transaction:
            connection.execute("ROLLBACK")
        raise
    return first, version


class RowError(ValueError):
    """A row fails its checksum or does not decode; the message says which."""


def checksum(*values: Any) -> int:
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
        return checksum(*values, selection_name, selection_score, action_shape)
    if selection_name is None and selection_score is None:
        return checksum(*values)
    return checksum(*values, selection_name, selection_score)


def encode_vectors(actions: Any) -> bytes:
    """The stored bytes of one action vector or of a stack of them."""
    return np.asarray(actions, dtype=VECTOR_DTYPE).tobytes()


def decode_vectors(data: bytes, shape: Sequence[int]) -> np.ndarray:
    """Action vectors from their stored bytes: ``(N, *shape)`` float64.

    :raises ValueError: when the bytes are not a whole number of vectors of that shape
    """
    return np.frombuffer(data, dtype=VECTOR_DTYPE).reshape(-1, *shape).astype(np.float64)


def encode_observation(observation: np.ndarray) -> tuple[str, str, bytes]:
    """(dtype, JSON shape, raw bytes) of one observation array.

    :raises TypeError: for an array of Python objects (they would need pickle)
    """
    array = np.ascontiguousarray(observation)
    if array.dtype.hasobject:
        raise TypeError(f"Cannot store observations of dtype {array.dtype} (no pickle): use numeric arrays")
    return array.dtype.str, json.dumps(list(array.shape)), array.tobytes()


def decode_array(dtype: str, shape: str, data: bytes) -> np.ndarray:
    """An observation from its stored dtype, JSON shape and raw bytes.

    :raises TypeError, ValueError: when they do not fit together
    """
    return np.frombuffer(data, dtype=np.dtype(dtype)).reshape(json.loads(shape)).copy()


def decode_observations(rows: Iterable[Sequence[Any]]) -> dict[str, np.ndarray]:
    """A label's observation, by Dict key (``""`` for a plain array), from its ``observations`` rows.

    :param rows: rows of columns ``label_id, key, dtype, shape, data, checksum``
    :raises RowError: when a row fails its checksum or does not decode
    """
    arrays = {}
    for row in rows:
        if checksum(*row[:-1]) != row[-1]:
            raise RowError("fails its checksum")
        try:
            arrays[str(row[1])] = decode_array(str(row[2]), str(row[3]), row[4])
        except (TypeError, ValueError) as error:
            raise RowError(f"does not decode ({error})") from error
    return arrays


def action_shape_of(text: str) -> tuple[int, ...]:
    """The shape of an action vector from its ``action_shape`` column (a JSON list of non-negative integers).

    :raises ValueError: when it is not one
    """
    shape = json.loads(text)
    if not isinstance(shape, list) or not shape or not all(type(n) is int and n >= 0 for n in shape):
        raise ValueError(f"action_shape {text!r} is not a JSON list of sizes")
    return tuple(shape)


@dataclass(frozen=True)
class EncodedAnswer:
    """The columns that hold an answer in its ``answers`` row, and how its labels' actions are stored.

    :param agent_actions: the agent's actions over the segment (``<i8`` integers, or float64 vectors)
    :param status: ``"skipped"``, ``"all_good"`` or ``"corrected"``
    :param corrections: JSON ``{"step": action}``
    :param action_shape: the JSON shape of an action vector; ``None`` for discrete actions
    """

    agent_actions: bytes
    status: str
    corrections: str
    action_shape: str | None

    def label_action(self, action: Any) -> int | bytes:
        """A label's action as its ``labels`` row holds it: an integer, or a vector's bytes."""
        return int(action) if self.action_shape is None else encode_vectors(action)


def encode_answer(query: Query, correction: Correction) -> EncodedAnswer:
    """The stored form of the answer ``correction`` to ``query``."""
    if not is_continuous(query):
        actions = {int(step): int(action) for step, action in sorted(correction.actions.items())}
        agent_actions = np.asarray(query.actions, dtype="<i8").tobytes()
        return EncodedAnswer(agent_actions, correction.status, json.dumps(actions), None)
    vectors = {int(step): np.asarray(action, dtype=np.float64) for step, action in sorted(correction.actions.items())}
    return EncodedAnswer(
        encode_vectors(query.actions),
        correction.status,
        json.dumps({step: vector.ravel().tolist() for step, vector in vectors.items()}),
        json.dumps(list(np.shape(query.actions)[1:])),
    )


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


def verified_answer(
    values: Sequence[Any],
    row_checksum: int,
    selection_name: str | None = None,
    selection_score: float | None = None,
    action_shape: str | None = None,
) -> StoredAnswer:
    """:func:`decode_answer` of an ``answers`` row whose checksum is ``row_checksum``, once the checksum holds.

    :raises RowError: when the row fails its checksum or does not decode
    """
    if answer_checksum(values, selection_name, selection_score, action_shape) != row_checksum:
        raise RowError("fails its checksum")
    try:
        return decode_answer(values, selection_name, selection_score, action_shape)
    except ValueError as error:
        raise RowError(f"does not decode ({error})") from error


ColumnTypes = tuple[type, ...]
"""The Python types a column's value can have as SQLite returns it."""

_PYTHON_TYPES = {"INTEGER": int, "TEXT": str, "REAL": float, "BLOB": bytes}
_ADD_COLUMN = re.compile(r"ALTER TABLE (\w+) ADD COLUMN (\w+)")


@functools.cache
def row_forms() -> dict[str, tuple[tuple[ColumnTypes, ...], ...]]:
    """The forms the rows of ``answers``, ``labels`` and ``observations`` take, read from :data:`SCHEMA`: for each
    form, the types of its values (``None`` for an ``INTEGER PRIMARY KEY``, which the rowid holds).

    A table has one form per schema version whose migrations later added columns to it (rows written before lack
    them), and one where the :data:`VECTOR_COLUMNS` hold bytes.
    """
    added: dict[str, dict[str, int]] = {}
    for version, statements in MIGRATIONS.items():
        for statement in statements:
            if match := _ADD_COLUMN.match(statement):
                added.setdefault(match[1], {})[match[2]] = version
    connection = sqlite3.connect(":memory:")
    try:
        connection.executescript(SCHEMA)
        forms: dict[str, tuple[tuple[ColumnTypes, ...], ...]] = {}
        for table in ("answers", "labels", "observations"):
            columns = connection.execute(f"PRAGMA table_info({table})").fetchall()
            rowid = [name for _, name, kind, _, _, key in columns if key] if sum(c[5] > 0 for c in columns) == 1 else []
            found: list[tuple[ColumnTypes, ...]] = []
            for version in range(1, SCHEMA_VERSION + 1):
                kept = [c for c in columns if added.get(table, {}).get(c[1], 0) < version]
                for vectors in ((), VECTOR_COLUMNS.get(table, ())):
                    form = tuple(_column_types(column, rowid, vectors) for column in kept)
                    if form not in found:
                        found.append(form)
            forms[table] = tuple(found)
        return forms
    finally:
        connection.close()


def _column_types(column: tuple[Any, ...], rowid: list[str], vectors: Sequence[str]) -> ColumnTypes:
    _, name, kind, not_null, _, key = column
    if name in rowid and kind == "INTEGER":
        return (type(None),)
    kind_type = bytes if name in vectors else _PYTHON_TYPES[kind]
    return (kind_type,) if not_null or key else (kind_type, type(None))
