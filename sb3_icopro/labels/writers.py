"""Writes begun and not committed: the note a label store's writer leaves until its batch commits, and whether the
process that left it still runs.

Each :meth:`~sb3_icopro.labels.store.LabelStore.record` first commits a note in ``pending_writes`` (run id, pid, the
process's start time, the queries), and deletes it in the batch's own transaction. A note whose process has died is
an interrupted write: none of its answers was stored.
"""

from __future__ import annotations

import json
import logging
import os
import pathlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

logger = logging.getLogger(__name__)

NOTES = "SELECT id, run_id, pid, pid_start, started_at, query_keys FROM pending_writes ORDER BY id"
"""The query that reads the notes, in the columns :func:`interrupted` takes."""

# (file, note id, start) of the interrupted writes this process has warned of: each is reported once, however often
# the file is opened.
_WARNED: set[tuple[str, int, float]] = set()


@dataclass(frozen=True)
class InterruptedWrite:
    """A :meth:`~sb3_icopro.labels.store.LabelStore.record` call whose writer died before committing: none of its
    answers was stored.

    :param run_id: the run it was writing for
    :param pid: the process that died
    :param started_at: when the write began (Unix time)
    :param query_keys: the (iteration, segment_index) of the queries it was writing
    :param note_id: the note's id in ``pending_writes``
        (see :meth:`~sb3_icopro.labels.store.LabelStore.discard_interrupted_writes`)
    """

    run_id: str
    pid: int
    started_at: float
    query_keys: tuple[tuple[int, int], ...]
    note_id: int


def start_time(pid: int) -> str | None:
    """When process ``pid`` started (Linux: clock ticks since boot), so that a reused pid is not taken for it;
    ``None`` where that cannot be read."""
    try:
        stat = pathlib.Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[-1].split()[19]


def process_alive(pid: int, started: str | None = None) -> bool:
    """Whether process ``pid`` runs (another user's process counts as running).

    :param pid: the process id
    :param started: its :func:`start_time` when it was seen; given, a process that reuses the pid is not it
    """
    if pid <= 0:
        return False
    if started is not None and pathlib.Path("/proc/self/stat").exists():
        return start_time(pid) == started
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def note(run_id: str, keys: Sequence[tuple[int, int]], now: float) -> tuple[Any, ...]:
    """The values of this process's note for a write of the queries ``keys``, in ``pending_writes``' columns
    ``run_id, pid, pid_start, started_at, query_keys``."""
    return (run_id, os.getpid(), start_time(os.getpid()), now, json.dumps([list(key) for key in keys]))


def interrupted(rows: Iterable[Sequence[Any]]) -> list[InterruptedWrite]:
    """The notes, among the rows :data:`NOTES` reads, of writers that have died (a write in progress is not one)."""
    return [
        InterruptedWrite(run_id, pid, started_at, tuple((int(i), int(s)) for i, s in json.loads(keys)), note_id)
        for note_id, run_id, pid, pid_start, started_at, keys in rows
        if not process_alive(pid, pid_start)
    ]


def warn_once(path: pathlib.Path, writes: Sequence[InterruptedWrite]) -> None:
    """One warning, with a count, for the interrupted writes of the store ``path`` this process has not warned of."""
    where = str(path.resolve())
    seen = {(where, write.note_id, write.started_at): write for write in writes}  # note ids are reused
    new = [key for key in seen if key not in _WARNED]
    _WARNED.update(seen)
    if new:
        queries = sorted({(write.run_id, *key) for write in writes for key in write.query_keys})
        logger.warning(
            "%s: %d label write(s) were interrupted before committing; their %d queries hold no answer (first: %s). "
            "A resumed run that stores them clears the notes; LabelStore.interrupted_writes() lists them, "
            "discard_interrupted_writes() deletes them",
            path,
            len(writes),
            len(queries),
            queries[:3],
        )
