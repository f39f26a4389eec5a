"""Checking a label store when it is opened: every row against its checksum, the database against its journal.

:func:`check_rows` reads every ``answers``, ``labels`` and ``observations`` row and checks its CRC32 and that it
belongs to an answer (a flipped byte anywhere in a row changes either the row's values, which its checksum covers,
or the ids that tie it to its answer). :func:`compare` sets the database beside its journal
(:mod:`sb3_icopro.labels.journal`): an answer the journal holds and the database lacks is damage, an answer the
database holds and the journal lacks (a writer killed between the two, a store of an earlier release) is to be
journaled. Problems are raised as :class:`Damage`, naming the answer.
"""

from __future__ import annotations

import pathlib
import re
import sqlite3
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

from sb3_icopro.labels.journal import ANSWER_COLUMNS, LABEL_COLUMNS, AnswerRows, Scan
from sb3_icopro.labels.pages import SQLitePages
from sb3_icopro.labels.rows import RowError, checksum, verified_answer

ANSWER_SQL = (
    "SELECT id, run_id, iteration, segment_index, env_index, agent_actions, status, corrections, labeler_name, "
    "created_at, checksum, selection_name, selection_score, action_shape FROM answers"
)
LABEL_SQL = "SELECT id, answer_id, step, agent_action, action, all_good, checksum FROM labels"
OBSERVATION_SQL = "SELECT label_id, key, dtype, shape, data, checksum FROM observations"
Key = tuple[str, int, int]
_CELL = re.compile(r"page (\d+) cell (\d+)")


class Damage(ValueError):
    """Damage found in a store; the message names the answer where it can."""


def named(answer_id: int | None, keys: dict[int, Key]) -> str:
    """``answer 12 (run 'r', iteration 3, segment 1)``, as much of it as is known."""
    if answer_id is None:
        return "an answer"
    if answer_id not in keys:
        return f"answer {answer_id}"
    run_id, iteration, segment = keys[answer_id]
    return f"answer {answer_id} (run {run_id!r}, iteration {iteration}, segment {segment})"


def read_rows(connection: sqlite3.Connection, answer_ids: Iterable[int]) -> list[AnswerRows]:
    """The rows of the answers ``answer_ids``, as the database holds them."""
    found = []
    for answer_id in answer_ids:
        answer = connection.execute(f"{ANSWER_SQL} WHERE id=?", (answer_id,)).fetchone()
        labels = connection.execute(f"{LABEL_SQL} WHERE answer_id=? ORDER BY id", (answer_id,)).fetchall()
        observations = [
            row
            for (label_id, *_) in labels
            for row in connection.execute(f"{OBSERVATION_SQL} WHERE label_id=? ORDER BY key", (label_id,))
        ]
        found.append(AnswerRows(tuple(answer), tuple(map(tuple, labels)), tuple(map(tuple, observations))))
    return found


def _scanned(
    connection: sqlite3.Connection, sql: str, table: str, owner: Callable[[Any], set[int]], keys: dict[int, Key]
) -> Iterator[Any]:
    """The rows of ``sql``; where SQLite cannot read one, :class:`Damage` naming the answers ``owner`` finds for the
    rowids around it (``owner(rowid, row before, row after)``)."""
    try:
        yield from connection.execute(f"{sql} ORDER BY rowid")
    except (sqlite3.DatabaseError, UnicodeDecodeError) as error:
        rowids = [rowid for (rowid,) in connection.execute(f"SELECT rowid FROM {table} ORDER BY rowid")]
        rows: list[Any] = []
        for rowid in rowids:
            try:
                rows.append(connection.execute(f"{sql} WHERE rowid=?", (rowid,)).fetchone())
            except (sqlite3.DatabaseError, UnicodeDecodeError):
                rows.append(None)
        bad = [index for index, row in enumerate(rows) if row is None] or [len(rows)]
        index = bad[0]
        before = rows[index - 1] if index > 0 else None
        after = next((row for row in rows[index + 1 :] if row is not None), None)
        answers = sorted(owner((rowids[index] if index < len(rowids) else None, before, after)))
        who = " or ".join(named(answer_id, keys) for answer_id in answers) or "an answer"
        raise Damage(f"{who}: a row of its {table} cannot be read ({error})") from error


def check_rows(connection: sqlite3.Connection, owners: dict[int, int], keys: dict[int, Key]) -> None:
    """Check every row of the store against its checksum and its answer.

    :param owners: label id -> answer id, as the journal has them (to name the answer of a damaged label)
    :param keys: answer id -> query, as the journal has them (to name an answer whose row is damaged)
    :raises Damage: naming the first answer found damaged
    """
    steps: dict[int, list[int]] = {}
    keys = dict(keys)

    def answer_at(around: Any) -> set[int]:
        rowid, before, after = around
        return {rowid} if rowid is not None else {row[0] for row in (before, after) if row is not None}

    def owner_of_label(around: Any) -> set[int]:
        rowid, before, after = around
        found = {owners[rowid]} if rowid in owners else set()
        return found or {row[1] for row in (before, after) if row is not None}

    def owner_of_observation(around: Any) -> set[int]:
        _, before, after = around
        return {owners.get(row[0], -1) for row in (before, after) if row is not None} - {-1}

    for row in _scanned(connection, ANSWER_SQL, "answers", answer_at, keys):
        answer_id, *values = row
        keys.setdefault(answer_id, (values[0], values[1], values[2]))
        try:
            answer = verified_answer(values[:9], values[9], *values[10:13])
        except RowError as error:
            raise Damage(f"{named(answer_id, keys)}: its row {error}") from error
        steps[answer_id] = answer.correction.labeled_steps(len(answer.agent_actions))
    seen: dict[int, list[int]] = {}
    label_answers: dict[int, int] = {}
    previous = None
    for label_id, answer_id, step, *rest in _scanned(connection, LABEL_SQL, "labels", owner_of_label, keys):
        # A label whose ids are damaged is named by the journal, else by the label before it (an answer's labels
        # are written together).
        owner = owners.get(label_id, answer_id if isinstance(answer_id, int) else previous)
        previous = owner
        if checksum(answer_id, step, *rest[:-1]) != rest[-1] or owner != answer_id or answer_id not in steps:
            raise Damage(f"{named(owner, keys)}: its label {label_id} (step {step}) fails its checksum")
        seen.setdefault(answer_id, []).append(step)
        label_answers[label_id] = answer_id
    for answer_id, expected in steps.items():
        if sorted(seen.get(answer_id, [])) != expected:
            raise Damage(f"{named(answer_id, keys)}: labels of steps {sorted(seen.get(answer_id, []))}, {expected} expected")
    observed: set[int] = set()
    for row in _scanned(connection, OBSERVATION_SQL, "observations", owner_of_observation, keys):
        label_id = row[0]
        if checksum(*row[:-1]) != row[-1] or label_id not in label_answers:
            owner = label_answers.get(label_id, owners.get(label_id)) if isinstance(label_id, int) else None
            raise Damage(f"{named(owner, keys)}: an observation of label {label_id} fails its checksum")
        observed.add(label_id)
    for label_id, answer_id in label_answers.items():
        if label_id not in observed:
            raise Damage(f"{named(answer_id, keys)}: its label {label_id} has lost its observation")


def answers_at_cells(path: pathlib.Path, problems: Sequence[str], owners: dict[int, int], keys: dict[int, Key]) -> list[int]:
    """The answers whose rows lie in the cells that SQLite's ``quick_check`` names ("On tree page 6 cell 20: Rowid
    85 out of order"): a cell whose rowid was damaged still holds values that name its answer."""
    cells = {(int(page), int(cell)) for text in problems for page, cell in _CELL.findall(text)}
    by_key: dict[tuple[Any, ...], int] = {key: answer_id for answer_id, key in keys.items()}
    found: set[int] = set()
    if not cells:
        return []
    with SQLitePages(path) as pages:
        counts: dict[int, int] = {}
        for row in pages.rows():
            index = counts[row.page] = counts.get(row.page, -1) + 1
            values = row.values
            if (row.page, index) not in cells:
                continue
            if len(values) == ANSWER_COLUMNS:
                answer_id = by_key.get((values[1], values[2], values[3]))
            elif len(values) == LABEL_COLUMNS:
                answer_id = values[1] if isinstance(values[1], int) else None
            else:
                answer_id = owners.get(values[0]) if values and isinstance(values[0], int) else None
            if answer_id is not None:
                found.add(answer_id)
    return sorted(found)


def compare(scan: Scan | None, stored: dict[int, Key]) -> list[int]:
    """The answers the database holds that the journal lacks (to journal), once the two agree on the rest.

    :param scan: the journal as read (``None``: there is none yet)
    :param stored: answer id -> query, of every answer the database holds
    :raises Damage: when the journal holds an answer the database lacks or holds differently, or is damaged
        between intact records
    """
    journaled: dict[int, Key] = {}
    if scan is not None:
        if scan.damaged_inside:
            raise Damage(f"its answer journal is damaged at byte {scan.damaged_inside[0]}")
        for _, rows in scan.records:
            journaled[rows.answer_id] = rows.key
    for answer_id, key in sorted(journaled.items()):
        if stored.get(answer_id) != key:
            problem = "lacks" if answer_id not in stored else f"holds {named(answer_id, stored)} in place of"
            raise Damage(f"the database {problem} {named(answer_id, journaled)}, which its answer journal holds")
    return sorted(set(stored) - set(journaled))
