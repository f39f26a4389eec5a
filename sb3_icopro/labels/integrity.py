"""Checking a label store when it is opened: every row against its checksum, the database against its journal.

:func:`check_rows` reads every ``answers``, ``labels`` and ``observations`` row and checks its CRC32 and that it
belongs to an answer (a flipped byte anywhere in a row changes either the row's values, which its checksum covers,
or the ids that tie it to its answer). :func:`compare` sets the database beside its journal
(:mod:`sb3_icopro.labels.journal`): an answer the journal holds and the database lacks is damage, an answer the
database holds and the journal lacks (a writer killed between the two, a store of an earlier release) is to be
journaled. Problems are raised as :class:`Damage`, naming the answer.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterable, Iterator, Sequence
from typing import Any

from sb3_icopro.labels.journal import AnswerRows, Scan
from sb3_icopro.labels.rows import RowError, checksum, verified_answer

ANSWER_SQL = (
    "SELECT id, run_id, iteration, segment_index, env_index, agent_actions, status, corrections, labeler_name, "
    "created_at, checksum, selection_name, selection_score, action_shape FROM answers"
)
LABEL_SQL = "SELECT id, answer_id, step, agent_action, action, all_good, checksum FROM labels"
OBSERVATION_SQL = "SELECT label_id, key, dtype, shape, data, checksum FROM observations"
Key = tuple[str, int, int]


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


def _scanned(connection: sqlite3.Connection, sql: str, table: str, what: str) -> Iterator[Sequence[Any]]:
    """The rows of ``sql``; where SQLite cannot read one, :class:`Damage` naming the rowid after the last good one."""
    last = None
    try:
        for row in connection.execute(f"{sql} ORDER BY rowid"):
            last = row
            yield row
    except (sqlite3.DatabaseError, UnicodeDecodeError) as error:
        for (rowid,) in connection.execute(f"SELECT rowid FROM {table} ORDER BY rowid"):
            try:
                connection.execute(f"{sql} WHERE rowid=?", (rowid,)).fetchall()
            except (sqlite3.DatabaseError, UnicodeDecodeError):
                raise Damage(f"{what} row {rowid} cannot be read ({error})") from error
        raise Damage(f"{what} rows after {last!r:.60} cannot be read ({error})") from error


def check_rows(connection: sqlite3.Connection, owners: dict[int, int], keys: dict[int, Key]) -> None:
    """Check every row of the store against its checksum and its answer.

    :param owners: label id -> answer id, as the journal has them (to name the answer of a damaged label)
    :param keys: answer id -> query, as the journal has them (to name an answer whose row is damaged)
    :raises Damage: naming the first answer found damaged
    """
    steps: dict[int, list[int]] = {}
    keys = dict(keys)
    for row in _scanned(connection, ANSWER_SQL, "answers", "an answers"):
        answer_id, *values = row
        keys.setdefault(answer_id, (values[0], values[1], values[2]))
        try:
            answer = verified_answer(values[:9], values[9], *values[10:13])
        except RowError as error:
            raise Damage(f"{named(answer_id, keys)}: its row {error}") from error
        steps[answer_id] = answer.correction.labeled_steps(len(answer.agent_actions))
    seen: dict[int, list[int]] = {}
    label_answers: dict[int, int] = {}
    for label_id, answer_id, step, *rest in _scanned(connection, LABEL_SQL, "labels", "a labels"):
        owner = owners.get(label_id, answer_id)
        if checksum(answer_id, step, *rest[:-1]) != rest[-1] or owner != answer_id or answer_id not in steps:
            raise Damage(f"{named(owner, keys)}: its label {label_id} (step {step}) fails its checksum")
        seen.setdefault(answer_id, []).append(step)
        label_answers[label_id] = answer_id
    for answer_id, expected in steps.items():
        if sorted(seen.get(answer_id, [])) != expected:
            raise Damage(f"{named(answer_id, keys)}: labels of steps {sorted(seen.get(answer_id, []))}, {expected} expected")
    observed: set[int] = set()
    for row in _scanned(connection, OBSERVATION_SQL, "observations", "an observations"):
        label_id = row[0]
        if checksum(*row[:-1]) != row[-1] or label_id not in label_answers:
            owner = label_answers.get(label_id, owners.get(label_id)) if isinstance(label_id, int) else None
            raise Damage(f"{named(owner, keys)}: an observation of label {label_id} fails its checksum")
        observed.add(label_id)
    for label_id, answer_id in label_answers.items():
        if label_id not in observed:
            raise Damage(f"{named(answer_id, keys)}: its label {label_id} has lost its observation")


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
