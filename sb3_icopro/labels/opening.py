"""Opening a label store: making a new file, checking an old one (its header, length, tables, version, rows) and
its answer journal, migrating an earlier schema version; and the errors a store raises."""

from __future__ import annotations

import contextlib
import logging
import os
import pathlib
import sqlite3
import uuid

from sb3_icopro.labels.integrity import Damage, answers_at_cells, check_rows, compare, named, read_rows
from sb3_icopro.labels.journal import Journal, Scan, journal_path, scan
from sb3_icopro.labels.pages import PageFormatError
from sb3_icopro.labels.rows import MIGRATIONS, SCHEMA_VERSION, SQLITE_HEADER, TABLES, create_tables, migrate, schema_version

logger = logging.getLogger(__name__)

_KEYS = "SELECT id, run_id, iteration, segment_index FROM answers"


class LabelStoreError(RuntimeError):
    """A label store cannot be used as asked."""


class LabelStoreCorruptError(LabelStoreError):
    """The file is truncated, damaged, or not a label store. It has not been modified."""


class LabelStoreConflictError(LabelStoreError):
    """A different answer to the same query (run, iteration, segment) is already stored."""


def create(path: pathlib.Path) -> None:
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


def corrupt(path: pathlib.Path, problem: str) -> LabelStoreCorruptError:
    """The error for the store ``path`` that ``problem`` makes unusable."""
    return LabelStoreCorruptError(f"{path}: {problem}. The file was left as it is; see LabelStore.salvage")


def newer(path: pathlib.Path, version: int) -> LabelStoreError:
    return LabelStoreError(f"{path}: label store schema version {version}, this version of sb3-icopro reads {SCHEMA_VERSION}")


def connect(path: pathlib.Path, verify: bool) -> sqlite3.Connection:
    """A connection to the store ``path`` once its file, its tables and its version are checked (and migrated)."""
    with open(path, "rb") as file:
        header = file.read(100)
    if len(header) < 100 or not header.startswith(SQLITE_HEADER):
        raise corrupt(path, f"not a label store (not an SQLite database, {path.stat().st_size} bytes)")
    # One connection shared by the threads of this process (e.g. learn() in a thread), serialised by _lock.
    connection = sqlite3.connect(path, isolation_level=None, timeout=30.0, check_same_thread=False)
    try:
        connection.execute("PRAGMA journal_mode=DELETE")
        connection.execute("PRAGMA synchronous=FULL")
        connection.execute("PRAGMA foreign_keys=ON")
        # Opening rolls back a transaction a killed writer left half-done (SQLite's hot journal).
        page_size = connection.execute("PRAGMA page_size").fetchone()[0]
        page_count = connection.execute("PRAGMA page_count").fetchone()[0]
        actual = path.stat().st_size
        if page_size * page_count > actual:
            raise corrupt(path, f"truncated: {actual} bytes, the database needs {page_size * page_count}")
        if verify:
            problems = [row[0] for row in connection.execute("PRAGMA quick_check")]
            if problems != ["ok"]:
                raise corrupt(path, f"{_named_damage(path, connection, problems)}damaged ({'; '.join(problems[:3])})")
        tables = {row[0] for row in connection.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        missing = [table for table in TABLES if table not in tables]
        if missing:
            raise corrupt(path, f"not a label store (missing tables {missing})")
        version = schema_version(connection)
        if version is None:
            raise corrupt(path, "not a label store (no schema version)")
        if version in MIGRATIONS:
            _migrate(path, connection)
        elif version != SCHEMA_VERSION:
            connection.close()
            raise newer(path, version)
    except (sqlite3.DatabaseError, UnicodeDecodeError) as error:
        connection.close()
        raise corrupt(path, f"damaged or not a label store ({error})") from error
    except LabelStoreError:
        connection.close()
        raise
    return connection


def _migrate(path: pathlib.Path, connection: sqlite3.Connection) -> None:
    """Bring a store of an older schema version to :data:`SCHEMA_VERSION`, in one transaction."""
    try:
        migrated_from, version = migrate(connection)
    except sqlite3.OperationalError as error:
        raise LabelStoreError(
            f"{path}: this label store must be migrated to schema version {SCHEMA_VERSION} and could not be "
            f"({error}); open it once where it can be written"
        ) from error
    if version != SCHEMA_VERSION:
        raise newer(path, version)
    if migrated_from != version:
        logger.info("%s: label store migrated from schema version %d to %d", path, migrated_from, version)


def _check_rows(connection: sqlite3.Connection, found: Scan) -> None:
    """:func:`~sb3_icopro.labels.integrity.check_rows`, naming answers by what the journal ``found`` holds."""
    keys = {rows.answer_id: rows.key for _, rows in found.records}
    owners = {label[0]: rows.answer_id for _, rows in found.records for label in rows.labels}
    check_rows(connection, owners, keys)


def _named_damage(path: pathlib.Path, connection: sqlite3.Connection, problems: list[str]) -> str:
    """Where SQLite finds the file damaged: the damaged answer its rows or the cells of ``problems`` name
    (``"answer 3 (...): ...; "``), if any."""
    try:
        found = scan(journal_path(path))
        with contextlib.suppress(sqlite3.DatabaseError, UnicodeDecodeError):
            _check_rows(connection, found)
        keys = {rows.answer_id: rows.key for _, rows in found.records}
        owners = {label[0]: rows.answer_id for _, rows in found.records for label in rows.labels}
        answers = answers_at_cells(path, problems, owners, keys)
    except Damage as error:
        return f"{error}; "
    except (OSError, PageFormatError):
        return ""
    return "".join(f"{named(answer_id, keys)}: a row is damaged; " for answer_id in answers)


def check_journal(path: pathlib.Path, connection: sqlite3.Connection, journal: Journal, verify: bool) -> None:
    """Check the rows (``verify``) and the journal against the database; journal the answers it lacks."""
    try:
        with journal.locked():
            found = scan(journal.path)
            stored = {row[0]: tuple(row[1:]) for row in connection.execute(_KEYS)}
            try:
                if verify:
                    _check_rows(connection, found)
                missing = compare(found, stored)
                if missing or found.torn_tail:
                    rows = read_rows(connection, missing)
                    journal.append(rows, held=max(stored, default=0), truncate_at=found.end)
            except Damage as error:
                raise corrupt(path, str(error)) from error
            except sqlite3.DatabaseError as error:
                raise corrupt(path, f"damaged ({error})") from error
    except OSError as error:
        logger.warning("%s: its answer journal %s cannot be written (%s)", path, journal.path, error)
