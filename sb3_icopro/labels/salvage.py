"""Salvaging a label store: every answer whose rows are intact, in its pages or in its journal, copied into a new store.

A truncated file (a full disk, a copy cut short) is one SQLite refuses to read ("database disk image is
malformed") as soon as its b-tree points past the end. The rows themselves are still on the pages that remain:
:class:`~sb3_icopro.labels.pages.SQLitePages` reads every table-leaf cell of every whole page, whatever tree led
to it (at SQLite's default page size where the header is damaged). A row is recognised by its shape (the columns of
``answers``, ``labels`` or ``observations``, as :func:`~sb3_icopro.labels.rows.row_forms` reads them from the
schema) and trusted only when its CRC32 holds. The answer journal beside the file
(:mod:`sb3_icopro.labels.journal`) holds the same rows again, in the order they were committed, so any prefix of it
gives back every answer before the cut. An answer is copied only whole: its row, one label per expected step, and
every observation of each label, from either source; its run, labeler and time are kept.

The report accounts for every answer the store held (the count the journal's header keeps): copied + dropped =
held. The answers are written by the store that :meth:`~sb3_icopro.labels.store.LabelStore.salvage` opens on the
new file.
"""

from __future__ import annotations

import contextlib
import itertools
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

from sb3_icopro.labels.journal import journal_path, scan
from sb3_icopro.labels.pages import PageFormatError, SQLitePages, Value
from sb3_icopro.labels.rows import RowError, checksum, decode_observations, row_forms, verified_answer
from sb3_icopro.labels.types import Correction, Observation, Query

logger = logging.getLogger(__name__)


class SalvageWriter(Protocol):
    """What writes the salvaged answers of one run (a :class:`~sb3_icopro.labels.store.LabelStore`)."""

    def record(
        self,
        queries: Sequence[Query],
        corrections: Sequence[Correction],
        labeler_name: str,
        created_at: Sequence[float] | None = None,
    ) -> None:
        """Store the answers to ``queries``, answered at the times ``created_at``."""

    def close(self) -> None:
        """Close the file."""


Row = tuple[Any, ...]
"""A row's values, of the types its table's shape says."""
Key = tuple[str, int, int]
DEFAULT_PAGE_SIZE = 4096
"""SQLite's page size, assumed where the header that says it is damaged (a wrong guess finds no intact row)."""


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
    """What :meth:`~sb3_icopro.labels.store.LabelStore.salvage` copied, and what it could not: ``answers + dropped ==
    held``.

    :param answers: answers copied whole into the new store
    :param dropped: answers the store held that were not copied
    :param labels: labels copied
    :param pages: whole pages read
    :param pages_missing: pages the file's header names that the file does not hold
    :param lost_queries: (run id, iteration, segment index) of the dropped answers whose query is still known:
        ask these again
    :param held: answers the store held: the count its journal's header keeps, or (when that header is lost) the
        highest answer id found anywhere
    :param unnamed: dropped answers whose query is not known (``dropped - len(lost_queries)``)
    :param journal_records: intact records read from the answer journal
    """

    answers: int
    dropped: int
    labels: int
    pages: int
    pages_missing: int
    lost_queries: tuple[tuple[str, int, int], ...]
    held: int = 0
    unnamed: int = 0
    journal_records: int = 0

    def __str__(self) -> str:
        return (
            f"{self.answers} of {self.held} answers ({self.labels} labels) copied, {self.dropped} dropped "
            f"({len(self.lost_queries)} to ask again, {self.unnamed} unknown); {self.pages} whole pages read, "
            f"{self.pages_missing} missing; {self.journal_records} journal records read"
        )


def _answer_key(entry: tuple[Value, ...]) -> tuple[int, tuple[str, int, int]] | None:
    """(answer id, (run id, iteration, segment index)) of an entry of the answers' index; ``None`` for others."""
    if len(entry) != 4:
        return None
    run_id, iteration, segment_index, answer_id = entry
    if type(run_id) is str and type(iteration) is int and type(segment_index) is int and type(answer_id) is int:
        return answer_id, (run_id, iteration, segment_index)
    return None


@dataclass
class _Source:
    """Rows of one source (the database's pages, or the journal), by table."""

    answers: dict[int, Row]
    labels: dict[int, Row]
    observations: list[Row]

    def intact(self, source: pathlib.Path) -> dict[int, tuple[Query, Correction, str, float]]:
        """(query, answer, labeler, time) of every answer whose rows are all here and intact, by answer id."""
        labels_of: dict[int, dict[int, tuple[int, Row]]] = {}
        for label_id, values in self.labels.items():
            labels_of.setdefault(int(values[1]), {})[int(values[2])] = (label_id, values)
        observations_of: dict[int, dict[str, Row]] = {}
        for values in self.observations:
            observations_of.setdefault(int(values[0]), {})[str(values[1])] = values
        keys_of_run = _observation_keys_by_run(self.answers, self.labels, observations_of)
        found = {}
        for answer_id in sorted(self.answers):
            try:
                found[answer_id] = _rebuild(
                    answer_id, self.answers[answer_id], labels_of.get(answer_id, {}), observations_of, keys_of_run
                )
            except _Damaged as error:
                logger.info("salvage %s: answer %d not copied from here: %s", source, answer_id, error)
        return found


def _journal_source(path: pathlib.Path) -> tuple[_Source, int | None, int]:
    """The rows of the journal ``path`` (none when it is missing), the count its header keeps, its records."""
    if not path.exists():
        return _Source({}, {}, []), None, 0
    found = scan(path)
    source = _Source({}, {}, [])
    for _, rows in found.records:
        source.answers.setdefault(rows.answer_id, rows.answer)
        source.labels.update((int(label[0]), label) for label in rows.labels)
        source.observations.extend(rows.observations)
    return source, found.held, len(found.records)


def _page_source(readable: pathlib.Path, source: pathlib.Path) -> tuple[_Source, dict[int, Key], int, int]:
    """The rows the whole pages of the database hold, the answers its index names, pages read and missing."""
    try:
        pages = SQLitePages(readable, page_size_if_damaged=DEFAULT_PAGE_SIZE)
    except (PageFormatError, OSError) as error:
        logger.warning("salvage %s: no page of the database can be read (%s)", source, error)
        return _Source({}, {}, []), {}, 0, 0
    with pages:
        rows = _rows_by_table(pages.rows())
        # The answers' UNIQUE (run_id, iteration, segment_index) index names answers whose rows are gone.
        indexed = dict(key for entry in pages.index_entries() if (key := _answer_key(entry)) is not None)
        n_pages, expected = pages.n_pages, pages.expected_pages
    found = _Source(rows["answers"], rows["labels"], list(rows["observations"].values()))
    return found, indexed, n_pages, max((expected or 0) - n_pages, 0)


def salvage_store(
    source: str | pathlib.Path,
    destination: str | pathlib.Path,
    open_writer: Callable[[pathlib.Path, str], SalvageWriter],
) -> SalvageReport:
    """Copy every intact answer of ``source`` (its pages and its journal) into the new store ``destination``.

    :param source: the damaged store; only read, and its journal (:func:`~sb3_icopro.labels.journal.journal_path`)
    :param destination: the new store's file
    :param open_writer: opens ``destination`` for writing under a run id (called once per run salvaged)
    :return: what was copied, what was dropped
    :raises FileExistsError: when ``destination`` or its journal exists
    :raises PageFormatError: when neither the file nor its journal holds anything ("nothing to salvage")
    """
    source, destination = pathlib.Path(source), pathlib.Path(destination)
    if destination.exists() or journal_path(destination).exists():
        raise FileExistsError(f"{destination} exists: salvage writes a new store")
    journal, journal_held, n_records = _journal_source(journal_path(source))
    if source.exists():
        with _without_hot_journal(source) as readable:
            pages, indexed, n_pages, pages_missing = _page_source(readable, source)
    else:
        pages, indexed, n_pages, pages_missing = _Source({}, {}, []), {}, 0, 0
    if not n_pages and not n_records:
        raise PageFormatError(f"{source}: nothing to salvage (no whole page, no answer journal)")
    # The journal and the pages hold the same answers under the same ids: each is copied once.
    copies = {**pages.intact(source), **journal.intact(source)}
    n_labels = _write(copies, [pages, journal], destination, open_writer)
    # Answer ids run 1, 2, ... (rows are only ever added): the journal's header counts them; else the highest id seen.
    seen = [*pages.answers, *journal.answers, *(int(v[1]) for v in pages.labels.values()), *indexed]
    held = journal_held if journal_held is not None and journal_held >= max(seen, default=0) else max(seen, default=0)
    lost = [answer_id for answer_id in range(1, held + 1) if answer_id not in copies]
    keys = {i: (str(v[1]), int(v[2]), int(v[3])) for s in (pages, journal) for i, v in s.answers.items()}
    named = sorted({keys.get(i) or indexed[i] for i in lost if i in keys or i in indexed})
    report = SalvageReport(
        answers=len(copies),
        dropped=len(lost),
        labels=n_labels,
        pages=n_pages,
        pages_missing=pages_missing,
        lost_queries=tuple(named),
        held=held,
        unnamed=len(lost) - len(named),
        journal_records=n_records,
    )
    logger.warning("salvage %s -> %s: %s", source, destination, report)
    return report


def _write(
    copies: dict[int, tuple[Query, Correction, str, float]],
    sources: Sequence[_Source],
    destination: pathlib.Path,
    open_writer: Callable[[pathlib.Path, str], SalvageWriter],
) -> int:
    """Record ``copies`` in ``destination``, in answer order, a batch per run and labeler; return the labels copied."""
    run_of = {i: str(v[1]) for s in sources for i, v in s.answers.items() if i in copies}
    writers: dict[str, SalvageWriter] = {}
    n_labels = 0
    try:
        ordered = sorted(copies)
        for (run_id, name), group in itertools.groupby(ordered, key=lambda i: (run_of[i], copies[i][2])):
            batch = [copies[i] for i in group]
            if run_id not in writers:
                writers[run_id] = open_writer(destination, run_id)
            queries, corrections = [b[0] for b in batch], [b[1] for b in batch]
            writers[run_id].record(queries, corrections, labeler_name=name, created_at=[b[3] for b in batch])
            n_labels += sum(c.n_labels(len(q)) for q, c in zip(queries, corrections, strict=True))
    finally:
        for writer in writers.values():
            writer.close()
    return n_labels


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
) -> tuple[Query, Correction, str, float]:
    """The query an answer replied to (observations of its labeled states, others zero), its answer, labeler and
    time.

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
    return query, correction, answer.labeler_name, answer.created_at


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
