"""A durable label store: every answer is on disk before the algorithm uses it.

One SQLite file holds the answers of any number of runs. :class:`LabelStore` implements
:class:`~sb3_icopro.labels.types.LabelSink`, so ``ICoPro(..., label_store=LabelStore("labels.sqlite"))`` persists
each batch of answers (one transaction, ``synchronous=FULL``: :meth:`LabelStore.record` returns only once the
batch is on disk) after validation and before the labels enter the labeled buffer.

Each answer is also appended, whole and self-checking, to the answer journal beside the file
(``labels.sqlite.answers``, :mod:`sb3_icopro.labels.journal`) before ``record`` returns, so that a file cut at any
point gives back every answer before the cut. The rows (tables, migrations, checksums, encoding) are
:mod:`sb3_icopro.labels.rows`. Opening checks the file, every row's checksum and the journal
(:mod:`sb3_icopro.labels.opening`): a file that is truncated, damaged or not a label store is reported with
:class:`LabelStoreCorruptError`, naming the file and the damaged answer, and is never modified;
:meth:`LabelStore.salvage` copies what is intact, from the file and its journal, into a new store. An intact store
of an earlier schema version is migrated (and journaled) when it is opened; a store of a later version than this
code's is refused.
"""

from __future__ import annotations

import logging
import pathlib
import sqlite3
import threading
import time
import uuid
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from sb3_icopro.labels import writers
from sb3_icopro.labels.integrity import read_rows
from sb3_icopro.labels.journal import Journal, journal_path
from sb3_icopro.labels.opening import (
    LabelStoreConflictError,
    LabelStoreCorruptError,
    LabelStoreError,
    check_journal,
    connect,
    corrupt,
    create,
)
from sb3_icopro.labels.pages import PageFormatError
from sb3_icopro.labels.rows import (
    RowError,
    answer_checksum,
    checksum,
    decode_observations,
    decode_vectors,
    encode_answer,
    encode_observation,
    verified_answer,
)
from sb3_icopro.labels.salvage import SalvageReport, salvage_store
from sb3_icopro.labels.types import Correction, Query, StoredAnswer, StoredLabel
from sb3_icopro.labels.writers import InterruptedWrite

__all__ = ["LabelStore", "LabelStoreConflictError", "LabelStoreCorruptError", "LabelStoreError"]

logger = logging.getLogger(__name__)

_ANSWER_EXISTS = "SELECT 1 FROM answers WHERE run_id=? AND iteration=? AND segment_index=?"


class LabelStore:
    """Answers of labelers, in one SQLite file, appended durably.

    :param path: the store's file; created when missing
    :param run_id: the run that :meth:`record` writes under; ``None`` makes a new one (a random hex id).
        Reuse a run's id to resume it: re-recording an identical answer is a no-op, a different one an error
    :param verify: on opening, run SQLite's ``quick_check`` and check every row's checksum (a scan of the file) to find
        damage early; the journal is compared with the file either way
    :raises LabelStoreCorruptError: when the file is not an intact label store
    """

    def __init__(self, path: str | pathlib.Path, run_id: str | None = None, verify: bool = True) -> None:
        self.path = pathlib.Path(path)
        self.run_id = run_id if run_id is not None else uuid.uuid4().hex
        if not self.path.exists():
            create(self.path)
        self._lock = threading.RLock()
        self._connection = connect(self.path, verify)
        self.journal = Journal(journal_path(self.path))
        """The answer journal beside the file (:mod:`sb3_icopro.labels.journal`): each answer again, in order."""
        try:
            check_journal(self.path, self._connection, self.journal, verify)
        except BaseException:
            self._connection.close()
            raise
        self._warn_of_interrupted_writes()

    def _corrupt(self, problem: str) -> LabelStoreCorruptError:
        return corrupt(self.path, problem)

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
    def record(
        self,
        queries: Sequence[Query],
        corrections: Sequence[Correction],
        labeler_name: str,
        created_at: Sequence[float] | None = None,
    ) -> None:
        """Store the answers to ``queries`` in one transaction, then in the journal; return once both are on disk.

        :param queries: the queries that were asked
        :param corrections: one (validated) answer per query
        :param labeler_name: who answered
        :param created_at: when each was answered (Unix time; default: now). Salvage keeps the original times
        :raises LabelStoreConflictError: when this run already holds a different answer to one of the queries
            (then nothing of the batch is stored)
        """
        if len(queries) != len(corrections) or (created_at is not None and len(created_at) != len(queries)):
            raise ValueError(f"{len(queries)} queries but {len(corrections)} answers")
        if not queries:
            return
        note = writers.note(self.run_id, [query.key for query in queries], time.time())
        times = [time.time()] * len(queries) if created_at is None else [float(t) for t in created_at]
        with self._lock, self.journal.locked():
            self._record_locked(queries, corrections, labeler_name, note, times)

    def _record_locked(
        self,
        queries: Sequence[Query],
        corrections: Sequence[Correction],
        labeler_name: str,
        note: tuple[Any, ...],
        times: Sequence[float],
    ) -> None:
        connection = self._connection
        try:
            # The intent is committed first, so a writer killed mid-batch leaves a trace that is reported.
            pending = connection.execute(
                "INSERT INTO pending_writes (run_id, pid, pid_start, started_at, query_keys) VALUES (?, ?, ?, ?, ?)", note
            ).lastrowid
            connection.execute("BEGIN IMMEDIATE")
            try:
                new = [
                    answer_id
                    for query, correction, now in zip(queries, corrections, times, strict=True)
                    if (answer_id := self._insert_answer(query, correction, labeler_name, now)) is not None
                ]
                # Read back as SQLite holds them, so that the journal's rows are the database's, byte for byte.
                journaled = read_rows(connection, new)
                held = self._count("SELECT MAX(id) FROM answers")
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
        if journaled:
            try:
                self.journal.append(journaled, held)
            except OSError as error:  # the answers are in the database; the next opening journals them
                logger.warning("%s: could not append to its answer journal (%s)", self.path, error)

    def _insert_answer(self, query: Query, correction: Correction, labeler_name: str, now: float) -> int | None:
        """Insert one answer's rows; return its id (``None`` when the same answer was stored already)."""
        encoded = encode_answer(query, correction)
        existing = self._connection.execute(
            "SELECT agent_actions, status, corrections, action_shape FROM answers "
            "WHERE run_id=? AND iteration=? AND segment_index=?",
            (self.run_id, query.iteration, query.segment_index),
        ).fetchone()
        if existing is not None:
            if tuple(existing) == (encoded.agent_actions, encoded.status, encoded.corrections, encoded.action_shape):
                return None  # the same answer again (a resumed run): stored once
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
        assert answer_id is not None  # an INSERT sets it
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
        return answer_id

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
