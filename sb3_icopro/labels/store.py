"""A durable label store: every answer is on disk before the algorithm uses it.

One SQLite file holds the answers of any number of runs. :class:`LabelStore` implements
:class:`~sb3_icopro.labels.types.LabelSink`, so ``ICoPro(..., label_store=LabelStore("labels.sqlite"))`` persists
each batch of answers (one transaction, ``synchronous=FULL``: :meth:`LabelStore.record` returns only once the
batch is on disk) after validation and before the labels enter the labeled buffer.

The rows (tables, migrations, checksums, encoding) are :mod:`sb3_icopro.labels.rows`. A file that is truncated,
damaged or not a label store is reported with :class:`LabelStoreCorruptError`, naming the file, and is never
modified; :meth:`LabelStore.salvage` copies what is intact into a new file. An intact store of an earlier schema
version is migrated when it is opened; a store of a later version than this code's is refused.
"""

from __future__ import annotations

import logging
import os
import pathlib
import sqlite3
import threading
import time
import uuid
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from sb3_icopro.labels import writers
from sb3_icopro.labels.pages import PageFormatError
from sb3_icopro.labels.rows import (
    MIGRATIONS,
    SCHEMA_VERSION,
    SQLITE_HEADER,
    TABLES,
    RowError,
    answer_checksum,
    checksum,
    create_tables,
    decode_observations,
    decode_vectors,
    encode_answer,
    encode_observation,
    migrate,
    schema_version,
    verified_answer,
)
from sb3_icopro.labels.salvage import SalvageReport, salvage_store
from sb3_icopro.labels.types import Correction, Query, StoredAnswer, StoredLabel
from sb3_icopro.labels.writers import InterruptedWrite

logger = logging.getLogger(__name__)

_ANSWER_EXISTS = "SELECT 1 FROM answers WHERE run_id=? AND iteration=? AND segment_index=?"


class LabelStoreError(RuntimeError):
    """A label store cannot be used as asked."""


class LabelStoreCorruptError(LabelStoreError):
    """The file is truncated, damaged, or not a label store. It has not been modified."""


class LabelStoreConflictError(LabelStoreError):
    """A different answer to the same query (run, iteration, segment) is already stored."""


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
                create_tables(connection)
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

    def _newer(self, version: int) -> LabelStoreError:
        return LabelStoreError(
            f"{self.path}: label store schema version {version}, this version of sb3-icopro reads {SCHEMA_VERSION}"
        )

    def _open(self, verify: bool) -> sqlite3.Connection:
        with open(self.path, "rb") as file:
            header = file.read(100)
        if len(header) < 100 or not header.startswith(SQLITE_HEADER):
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
            missing = [table for table in TABLES if table not in tables]
            if missing:
                raise self._corrupt(f"not a label store (missing tables {missing})")
            version = schema_version(connection)
            if version is None:
                raise self._corrupt("not a label store (no schema version)")
            if version in MIGRATIONS:
                self._migrate(connection)
            elif version != SCHEMA_VERSION:
                connection.close()
                raise self._newer(version)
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
            migrated_from, version = migrate(connection)
        except sqlite3.OperationalError as error:
            raise LabelStoreError(
                f"{self.path}: this label store must be migrated to schema version {SCHEMA_VERSION} and could not be "
                f"({error}); open it once where it can be written"
            ) from error
        if version != SCHEMA_VERSION:
            raise self._newer(version)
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
        note = writers.note(self.run_id, [query.key for query in queries], time.time())
        with self._lock:
            self._record_locked(queries, corrections, labeler_name, note)

    def _record_locked(
        self, queries: Sequence[Query], corrections: Sequence[Correction], labeler_name: str, note: tuple[Any, ...]
    ) -> None:
        connection = self._connection
        try:
            # The intent is committed first, so a writer killed mid-batch leaves a trace that is reported.
            pending = connection.execute(
                "INSERT INTO pending_writes (run_id, pid, pid_start, started_at, query_keys) VALUES (?, ?, ?, ?, ?)", note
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
        encoded = encode_answer(query, correction)
        existing = self._connection.execute(
            "SELECT agent_actions, status, corrections, action_shape FROM answers "
            "WHERE run_id=? AND iteration=? AND segment_index=?",
            (self.run_id, query.iteration, query.segment_index),
        ).fetchone()
        if existing is not None:
            if tuple(existing) == (encoded.agent_actions, encoded.status, encoded.corrections, encoded.action_shape):
                return  # the same answer again (a resumed run): stored once
            raise LabelStoreConflictError(
                f"{self.path}: run {self.run_id!r} already holds a different answer to iteration {query.iteration}, "
                f"segment {query.segment_index}; record a replayed run under a new run_id"
            )
        query_columns = (self.run_id, query.iteration, query.segment_index, query.env_index)
        answer = (*query_columns, encoded.agent_actions, encoded.status, encoded.corrections, labeler_name, now)
        # + 0.0 turns -0.0, which SQLite reads back as 0.0, into 0.0 before it is checksummed.
        score = None if query.selection_score is None else float(query.selection_score) + 0.0
        selection = (query.selection_name, score)
        answer_id = self._connection.execute(
            "INSERT INTO answers (run_id, iteration, segment_index, env_index, agent_actions, status, corrections, "
            "labeler_name, created_at, checksum, selection_name, selection_score, action_shape) "
            "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (*answer, answer_checksum(answer, *selection, encoded.action_shape), *selection, encoded.action_shape),
        ).lastrowid
        observations = query.observations
        items = list(observations.items()) if isinstance(observations, dict) else [("", observations)]
        actions = {int(step): action for step, action in correction.actions.items()}
        for step in correction.labeled_steps(len(query)):
            agent_action = encoded.label_action(query.actions[step])
            action = encoded.label_action(actions[step]) if step in actions else agent_action
            label = (answer_id, step, agent_action, action, int(correction.all_good))
            label_id = self._connection.execute(
                "INSERT INTO labels (answer_id, step, agent_action, action, all_good, checksum) VALUES (?, ?, ?, ?, ?, ?)",
                (*label, checksum(*label)),
            ).lastrowid
            for key, array in items:
                observation = (label_id, key, *encode_observation(np.asarray(array[step])))
                self._connection.execute(
                    "INSERT INTO observations (label_id, key, dtype, shape, data, checksum) VALUES (?, ?, ?, ?, ?, ?)",
                    (*observation, checksum(*observation)),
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
        *values, row_checksum, selection_name, selection_score, action_shape, answer_id = row
        try:
            return verified_answer(values, row_checksum, selection_name, selection_score, action_shape)
        except RowError as error:
            raise self._corrupt(f"answer {answer_id} (iteration {values[1]}, segment {values[2]}) {error}") from error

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
        if label is None or checksum(*label[:-1]) != label[-1]:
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
        try:
            observations = decode_observations(observation_rows)
        except RowError as error:
            raise self._corrupt(f"the observation of label {label_id} {error}") from error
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
        return writers.interrupted(self._rows(writers.NOTES))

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
        writers.warn_once(self.path, self.interrupted_writes())

    # -------------------------------------------------------------------------------------------------- salvage
    @classmethod
    def salvage(cls, source: str | pathlib.Path, destination: str | pathlib.Path) -> SalvageReport:
        """Copy every answer of a damaged or truncated store that is intact (with all its labels) into a new store.

        The file is read page by page (:mod:`sb3_icopro.labels.salvage`), so a file cut at any byte gives back
        every answer whose rows lie in its whole pages. ``source`` is only read. Run ids, labeler names and
        observations are kept; times become the salvage's.

        :return: what was copied, what was dropped (a count, and the queries to ask again)
        :raises FileExistsError: when ``destination`` exists
        :raises LabelStoreCorruptError: when ``source`` is not an SQLite file at all
        """
        try:
            return salvage_store(source, destination, lambda path, run_id: cls(path, run_id=run_id, verify=False))
        except PageFormatError as error:
            raise LabelStoreCorruptError(str(error)) from error
