"""Salvaging a label store: every answer whose rows are intact, read page by page, copied into a new store.

A truncated file (a full disk, a copy cut short) is one SQLite refuses to read ("database disk image is
malformed") as soon as its b-tree points past the end. The rows themselves are still on the pages that remain:
:class:`~sb3_icopro.labels.pages.SQLitePages` reads every table-leaf cell of every whole page, whatever tree
led to it. A row is recognised by its shape (the columns of ``answers``, ``labels`` or ``observations``, as
:func:`~sb3_icopro.labels.rows.row_forms` reads them from the schema) and trusted only when its CRC32 holds. An
answer is copied only whole: its row, one label per expected step, and every observation of each label.

The answers are written by the store that :meth:`~sb3_icopro.labels.store.LabelStore.salvage` opens on the new file.
"""

from __future__ import annotations

import contextlib
import logging
import pathlib
import shutil
import sqlite3
import tempfile
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from sb3_icopro.labels.pages import PageFormatError, SQLitePages, Value
from sb3_icopro.labels.rows import RowError, checksum, decode_observations, row_forms, verified_answer
from sb3_icopro.labels.types import Correction, Observation, Query

logger = logging.getLogger(__name__)


class SalvageWriter(Protocol):
    """What writes the salvaged answers of one run (a :class:`~sb3_icopro.labels.store.LabelStore`)."""

    def record(self, queries: Sequence[Query], corrections: Sequence[Correction], labeler_name: str) -> None:
        """Store the answers to ``queries``."""

    def close(self) -> None:
        """Close the file."""


Row = tuple[Any, ...]
"""A row's values, of the types its table's shape says."""


class _Damaged(ValueError):
    """An answer that cannot be copied whole."""


def _table_of(values: tuple[Value, ...]) -> tuple[str, tuple[Any, ...]] | None:
    """(table, values as the ``sqlite3`` module returns them) of a row of the store's tables, else ``None``."""
    for table, forms in row_forms().items():
        for kinds in forms:
            if len(values) != len(kinds):
                continue
            # SQLite stores a whole REAL as an integer: read it back as the float it was.
            read = tuple(float(v) if float in k and type(v) is int else v for v, k in zip(values, kinds, strict=True))
            if all(type(value) in kind for value, kind in zip(read, kinds, strict=True)):
                return table, read
    return None


@dataclass(frozen=True)
class SalvageReport:
    """What :meth:`~sb3_icopro.labels.store.LabelStore.salvage` copied.

    :param answers: answers copied whole into the new store
    :param dropped: answers known to have been in the file and not copied; a lower bound, since an answer whose
        every trace (its row, its labels, its index entry) was on lost pages leaves nothing to count
    :param labels: labels copied
    :param pages: whole pages read
    :param pages_missing: pages the file's header names that the file does not hold
    :param lost_queries: (run id, iteration, segment index) of the dropped answers whose query is still known:
        ask these again
    """

    answers: int
    dropped: int
    labels: int
    pages: int
    pages_missing: int
    lost_queries: tuple[tuple[str, int, int], ...]

    def __str__(self) -> str:
        return (
            f"{self.answers} answers ({self.labels} labels) copied, {self.dropped} dropped; "
            f"{self.pages} whole pages read, {self.pages_missing} missing"
        )


def _answer_key(entry: tuple[Value, ...]) -> tuple[int, tuple[str, int, int]] | None:
    """(answer id, (run id, iteration, segment index)) of an entry of the answers' index; ``None`` for others."""
    if len(entry) != 4:
        return None
    run_id, iteration, segment_index, answer_id = entry
    if type(run_id) is str and type(iteration) is int and type(segment_index) is int and type(answer_id) is int:
        return answer_id, (run_id, iteration, segment_index)
    return None


def salvage_store(
    source: str | pathlib.Path,
    destination: str | pathlib.Path,
    open_writer: Callable[[pathlib.Path, str], SalvageWriter],
) -> SalvageReport:
    """Copy every intact answer of ``source`` into the new store ``destination``.

    :param source: the damaged store; only read
    :param destination: the new store's file
    :param open_writer: opens ``destination`` for writing under a run id (called once per run salvaged)
    :return: what was copied, what was dropped
    :raises FileExistsError: when ``destination`` exists
    :raises PageFormatError: when ``source`` is not an SQLite file at all ("nothing to salvage")
    """
    source, destination = pathlib.Path(source), pathlib.Path(destination)
    if destination.exists():
        raise FileExistsError(f"{destination} exists: salvage writes a new store")
    with _without_hot_journal(source) as readable:
        try:
            pages = SQLitePages(readable)
        except PageFormatError as error:
            raise PageFormatError(f"{source}: nothing to salvage ({error})") from error
        with pages:
            rows = _rows_by_table(pages.rows())
            # The answers' UNIQUE (run_id, iteration, segment_index) index names answers whose rows are gone.
            indexed = dict(key for entry in pages.index_entries() if (key := _answer_key(entry)) is not None)
            n_pages, expected = pages.n_pages, pages.expected_pages
    answers, labels, observations = rows["answers"], rows["labels"], rows["observations"]
    labels_of: dict[int, dict[int, tuple[int, Row]]] = {}
    for label_id, values in labels.items():
        labels_of.setdefault(int(values[1]), {})[int(values[2])] = (label_id, values)
    observations_of: dict[int, dict[str, Row]] = {}
    for values in observations.values():
        observations_of.setdefault(int(values[0]), {})[str(values[1])] = values
    keys_of_run = _observation_keys_by_run(answers, labels, observations_of)

    copied: set[int] = set()
    n_labels = 0
    writers: dict[str, SalvageWriter] = {}
    try:
        for answer_id in sorted(answers):
            try:
                query, correction, name = _rebuild(
                    answer_id, answers[answer_id], labels_of.get(answer_id, {}), observations_of, keys_of_run
                )
            except _Damaged as error:
                logger.info("salvage %s: answer %d not copied: %s", source, answer_id, error)
                continue
            run_id = str(answers[answer_id][1])
            if run_id not in writers:
                writers[run_id] = open_writer(destination, run_id)
            writers[run_id].record([query], [correction], labeler_name=name)
            copied.add(answer_id)
            n_labels += correction.n_labels(len(query))
    finally:
        for writer in writers.values():
            writer.close()
    # Answer ids run 1, 2, ... (rows are only ever added): the highest id seen says how many there were, at least.
    known = max([*answers, *(int(values[1]) for values in labels.values()), *indexed, 0])
    lost = [answer_id for answer_id in range(1, known + 1) if answer_id not in copied]
    keys = {answer_id: (str(values[1]), int(values[2]), int(values[3])) for answer_id, values in answers.items()}
    report = SalvageReport(
        answers=len(copied),
        dropped=len(lost),
        labels=n_labels,
        pages=n_pages,
        pages_missing=max((expected or 0) - n_pages, 0),
        lost_queries=tuple(sorted({keys.get(i) or indexed[i] for i in lost if i in keys or i in indexed})),
    )
    logger.warning("salvage %s -> %s: %s", source, destination, report)
    return report


@contextlib.contextmanager
def _without_hot_journal(source: pathlib.Path) -> Iterator[pathlib.Path]:
    """``source``, or, when a killed writer left a journal beside it, a private copy that SQLite has rolled back.

    The pages of a transaction that never committed can be in the file itself; the journal holds what they were.
    """
    journal = source.with_name(source.name + "-journal")
    if not journal.exists():
        yield source
        return
    with tempfile.TemporaryDirectory(prefix="icopro-salvage-") as folder:
        copy = pathlib.Path(folder) / source.name
        shutil.copyfile(source, copy)
        shutil.copyfile(journal, pathlib.Path(folder) / journal.name)
        connection = sqlite3.connect(copy)
        try:
            connection.execute("SELECT COUNT(*) FROM sqlite_master").fetchall()  # a first read rolls the journal back
        except sqlite3.DatabaseError as error:
            logger.warning("salvage %s: could not roll back %s (%s); reading the file as it is", source, journal, error)
        finally:
            connection.close()
        yield copy


def _rows_by_table(rows: Iterator[Any]) -> dict[str, dict[int, Row]]:
    """Rows of the store's tables by rowid; a rowid read twice with different values (a stale page) is left out."""
    tables: dict[str, dict[int, Row]] = {table: {} for table in row_forms()}
    ambiguous: set[tuple[str, int]] = set()
    for row in rows:
        found = _table_of(row.values)
        if found is None:
            continue
        table, values = found
        if table != "observations":
            values = (row.rowid, *values[1:])
        seen = tables[table].setdefault(row.rowid, values)
        if seen != values:
            ambiguous.add((table, row.rowid))
    for table, rowid in ambiguous:
        del tables[table][rowid]
    return tables


def _observation_keys_by_run(
    answers: dict[int, Row],
    labels: dict[int, Row],
    observations_of: dict[int, dict[str, Row]],
) -> dict[str, frozenset[str]]:
    """The observation keys a run's labels have (its env's Dict keys, or ``{""}``): the most common set."""
    counts: dict[str, Counter[frozenset[str]]] = {}
    for label_id, values in labels.items():
        answer = answers.get(int(values[1]))
        if answer is not None and label_id in observations_of:
            counts.setdefault(str(answer[1]), Counter())[frozenset(observations_of[label_id])] += 1
    return {run_id: counter.most_common(1)[0][0] for run_id, counter in counts.items()}


def _rebuild(
    answer_id: int,
    values: Row,
    labels: dict[int, tuple[int, Row]],
    observations_of: dict[int, dict[str, Row]],
    keys_of_run: dict[str, frozenset[str]],
) -> tuple[Query, Correction, str]:
    """The query an answer replied to (observations of its labeled states, others zero), its answer and labeler.

    :raises _Damaged: naming what is missing or fails its checksum
    """
    columns, row_checksum = values[1:10], values[10]
    # Rows written before a migration lack the later columns: NULL, as SQLite reads them.
    selection_name, selection_score, action_shape = (*values[11:14], None, None, None)[:3]
    try:
        answer = verified_answer(columns, row_checksum, selection_name, selection_score, action_shape)
    except RowError as error:
        raise _Damaged(f"its row {error}") from error
    correction = answer.correction
    length = len(answer.agent_actions)
    steps = correction.labeled_steps(length)
    if sorted(labels) != steps:
        raise _Damaged(f"labels of steps {sorted(labels)} found, steps {steps} expected")
    states: dict[int, dict[str, np.ndarray]] = {}
    for step in steps:
        label_id, label = labels[step]
        if checksum(*label[1:-1]) != label[-1]:
            raise _Damaged(f"label {label_id} fails its checksum")
        states[step] = _observation(label_id, observations_of.get(label_id, {}), keys_of_run.get(answer.run_id))
    query = Query(
        observations=_stack(states, length),
        actions=answer.agent_actions,
        rewards=np.zeros(length),
        infos=[{}] * length,
        iteration=answer.iteration,
        segment_index=answer.segment_index,
        buffer_positions=np.full(length, -1),
        env_index=answer.env_index,
        selection_name=answer.selection_name,
        selection_score=answer.selection_score,
    )
    return query, correction, answer.labeler_name


def _observation(label_id: int, rows: dict[str, Row], run_keys: frozenset[str] | None) -> dict[str, np.ndarray]:
    if not rows or (run_keys is not None and frozenset(rows) != run_keys):
        raise _Damaged(f"label {label_id} has observation keys {sorted(rows)}, its run's labels {sorted(run_keys or ())}")
    try:
        return decode_observations(rows.values())
    except RowError as error:
        raise _Damaged(f"the observation of label {label_id} {error}") from error


def _stack(states: dict[int, dict[str, np.ndarray]], length: int) -> Observation:
    """A (length, ...) observation array (a dict of them for Dict observations) with the labeled states filled in."""
    if not states:
        return np.zeros((length, 0))
    first = next(iter(states.values()))
    stacked = {key: np.zeros((length, *value.shape), value.dtype) for key, value in first.items()}
    for step, arrays in states.items():
        for key, value in arrays.items():
            if value.shape != stacked[key].shape[1:] or value.dtype != stacked[key].dtype:
                raise _Damaged(f"step {step}: observation {key!r} of shape {value.shape}, others {stacked[key].shape[1:]}")
            stacked[key][step] = value
    return stacked[""] if list(stacked) == [""] else stacked
