"""The answer journal: an append-only file beside a label store, one self-checking record per answer.

SQLite places rows wherever its b-trees have room, so a store cut short can lose old answers and keep new ones. The
journal (``labels.sqlite.answers`` beside ``labels.sqlite``) holds each answer again, whole, in the order the
answers were committed: its ``answers`` row, its ``labels`` rows and their ``observations`` rows, exactly as the
database holds them (ids and row checksums included). A file cut anywhere keeps every record that lies before the
cut, and each record is checked by its CRC32 before it is trusted.

The file starts with a 32-byte header: :data:`MAGIC`, the highest answer id journaled (how many answers the store
held: ids run 1, 2, ...) and the CRC32 of both. A record is :data:`RECORD_MAGIC`, the lengths of its JSON part and
of its blob part, the CRC32 of both parts, then the parts. The JSON part holds the rows as lists; a ``bytes`` value
is ``{"b": [start, length]}`` into the blob part. Nothing is unpickled or evaluated.

Writers append under an exclusive ``flock`` of the journal, held around the database commit and the append, so that
the records follow the commits and no answer is journaled twice.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import mmap
import os
import pathlib
import struct
import zlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

SUFFIX = ".answers"
"""The journal of ``labels.sqlite`` is ``labels.sqlite.answers``."""
MAGIC = b"sb3-icopro-ans1\n"
RECORD_MAGIC = b"\x00ICPANS\x01"
_HEADER = struct.Struct(">16sQI4x")
_RECORD = struct.Struct(">8sIII")
HEADER_SIZE = _HEADER.size
ANSWER_COLUMNS = 14
"""Values of a journaled ``answers`` row: ``id``, then the table's columns in order."""
LABEL_COLUMNS = 7
OBSERVATION_COLUMNS = 6

Values = tuple[Any, ...]


class JournalError(ValueError):
    """A journal that cannot be read or written as asked."""


def journal_path(store: str | pathlib.Path) -> pathlib.Path:
    """The journal beside the store ``store``."""
    store = pathlib.Path(store)
    return store.with_name(store.name + SUFFIX)


@dataclass(frozen=True)
class AnswerRows:
    """The rows that hold one answer in a store, as the database holds them.

    :param answer: the ``answers`` row: ``id``, then its columns (:data:`ANSWER_COLUMNS` values)
    :param labels: its ``labels`` rows: ``id, answer_id, step, agent_action, action, all_good, checksum``
    :param observations: their ``observations`` rows: ``label_id, key, dtype, shape, data, checksum``
    """

    answer: Values
    labels: tuple[Values, ...]
    observations: tuple[Values, ...]

    def __post_init__(self) -> None:
        if len(self.answer) != ANSWER_COLUMNS or type(self.answer[0]) is not int:
            raise JournalError(f"an answers row has {ANSWER_COLUMNS} values, id first; got {len(self.answer)}")
        if any(len(row) != LABEL_COLUMNS for row in self.labels):
            raise JournalError(f"a labels row has {LABEL_COLUMNS} values")
        if any(len(row) != OBSERVATION_COLUMNS for row in self.observations):
            raise JournalError(f"an observations row has {OBSERVATION_COLUMNS} values")

    @property
    def answer_id(self) -> int:
        return int(self.answer[0])

    @property
    def key(self) -> tuple[str, int, int]:
        """(run id, iteration, segment index): the query it answers."""
        return str(self.answer[1]), int(self.answer[2]), int(self.answer[3])


def _to_json(value: Any, blobs: list[bytes], size: list[int]) -> Any:
    if isinstance(value, bytes):
        blobs.append(value)
        size[0] += len(value)
        return {"b": [size[0] - len(value), len(value)]}
    return value


def encode(rows: AnswerRows) -> bytes:
    """The journal record of one answer."""
    blobs: list[bytes] = []
    size = [0]
    document = {
        "answer": [_to_json(v, blobs, size) for v in rows.answer],
        "labels": [[_to_json(v, blobs, size) for v in row] for row in rows.labels],
        "observations": [[_to_json(v, blobs, size) for v in row] for row in rows.observations],
    }
    text = json.dumps(document, separators=(",", ":")).encode()
    blob = b"".join(blobs)
    crc = zlib.crc32(blob, zlib.crc32(text))
    return _RECORD.pack(RECORD_MAGIC, len(text), len(blob), crc) + text + blob


def _from_json(value: Any, blob: bytes) -> Any:
    if isinstance(value, dict):
        start, length = value["b"]
        if not 0 <= start <= start + length <= len(blob):
            raise JournalError("a blob reference points outside its record")
        return blob[start : start + length]
    return value


def decode(text: bytes, blob: bytes) -> AnswerRows:
    """The rows of a record whose CRC holds.

    :raises JournalError: when its parts are not a journal record
    """
    try:
        document = json.loads(text)
        return AnswerRows(
            answer=tuple(_from_json(v, blob) for v in document["answer"]),
            labels=tuple(tuple(_from_json(v, blob) for v in row) for row in document["labels"]),
            observations=tuple(tuple(_from_json(v, blob) for v in row) for row in document["observations"]),
        )
    except (ValueError, KeyError, TypeError) as error:
        raise JournalError(f"a record does not decode ({error})") from error


@dataclass(frozen=True)
class Scan:
    """What a journal holds, read from start to end.

    :param records: (offset, rows) of every record whose CRC holds, in file order
    :param held: the highest answer id its header names (``None`` when the header is damaged or missing)
    :param damaged: offsets of stretches that are not intact records (a flipped byte, a torn write)
    :param end: the offset just past the last intact record (where a torn tail starts)
    :param size: the file's size
    """

    records: tuple[tuple[int, AnswerRows], ...]
    held: int | None
    damaged: tuple[int, ...]
    end: int
    size: int

    @property
    def damaged_inside(self) -> tuple[int, ...]:
        """Offsets of damaged stretches followed by intact records (not a torn tail)."""
        return tuple(offset for offset in self.damaged if offset < self.end)

    @property
    def torn_tail(self) -> bool:
        """Bytes after the last intact record: a write cut short (a crash, a full disk) or a cut file."""
        return self.end < self.size


def scan(path: str | pathlib.Path) -> Scan:
    """Read every intact record of the journal ``path``; a damaged stretch is passed over to the next record.

    :raises FileNotFoundError: when there is no journal
    """
    with open(path, "rb") as file:
        size = os.fstat(file.fileno()).st_size
        if size == 0:
            return Scan((), None, (), 0, 0)
        with mmap.mmap(file.fileno(), size, access=mmap.ACCESS_READ) as data:  # a journal of images can be large
            return _scan(data)


def _scan(data: mmap.mmap) -> Scan:
    held = None
    if len(data) >= HEADER_SIZE:
        magic, count, crc = _HEADER.unpack_from(data)
        if magic == MAGIC and crc == zlib.crc32(data[:24]):
            held = count
    records: list[tuple[int, AnswerRows]] = []
    damaged: list[int] = []
    offset = end = HEADER_SIZE if data[: len(MAGIC)] == MAGIC else 0
    while offset < len(data):
        rows = _record_at(data, offset)
        if rows is None:
            damaged.append(offset)
            found = data.find(RECORD_MAGIC, offset + 1)
            if found < 0:
                break
            offset = found
            continue
        record, offset = rows
        records.append(record)
        end = offset
    return Scan(tuple(records), held, tuple(damaged), end, len(data))


def _record_at(data: mmap.mmap, offset: int) -> tuple[tuple[int, AnswerRows], int] | None:
    """((offset, rows), offset after it) of an intact record at ``offset``, else ``None``."""
    if offset + _RECORD.size > len(data):
        return None
    magic, n_text, n_blob, crc = _RECORD.unpack_from(data, offset)
    start = offset + _RECORD.size
    end = start + n_text + n_blob
    if magic != RECORD_MAGIC or end > len(data) or zlib.crc32(data[start:end]) != crc:
        return None
    try:
        rows = decode(data[start : start + n_text], data[start + n_text : end])
    except JournalError:
        return None
    return (offset, rows), end


class Journal:
    """Appending to the journal of a store.

    :param path: the journal's file (:func:`journal_path` of the store); made on the first append
    """

    def __init__(self, path: str | pathlib.Path) -> None:
        self.path = pathlib.Path(path)

    @contextlib.contextmanager
    def locked(self) -> Iterator[None]:
        """An exclusive ``flock`` of the journal, made (a header, no records) when missing.

        :raises OSError: when it can be neither made nor opened
        """
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except PermissionError:  # a store that can only be read: lock it all the same
            fd = os.open(self.path, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            if os.fstat(fd).st_size == 0 and os.access(self.path, os.W_OK):
                os.pwrite(fd, self._header(0), 0)
                os.fsync(fd)
                _fsync_directory(self.path.parent)
            yield
        finally:
            os.close(fd)

    def append(self, answers: Sequence[AnswerRows], held: int, truncate_at: int | None = None) -> None:
        """Append the records of ``answers``, set the header's answer count to ``held``, and fsync; call it
        under :meth:`locked`.

        :param truncate_at: first cut the file there (a torn tail, whose answers the database holds)
        """
        fd = os.open(self.path, os.O_RDWR)
        try:
            if truncate_at is not None:
                os.ftruncate(fd, max(truncate_at, HEADER_SIZE))
            os.pwrite(fd, b"".join(encode(rows) for rows in answers), os.fstat(fd).st_size)
            os.pwrite(fd, self._header(held), 0)
            os.fsync(fd)
        finally:
            os.close(fd)

    @staticmethod
    def _header(held: int) -> bytes:
        head = struct.pack(">16sQ", MAGIC, held)
        return _HEADER.pack(MAGIC, held, zlib.crc32(head))


def _fsync_directory(path: pathlib.Path) -> None:
    directory = os.open(path, os.O_RDONLY)
    try:
        os.fsync(directory)
    finally:
        os.close(directory)
