"""Reading the rows of an SQLite file page by page, without SQLite: what a truncated or damaged file still holds.

SQLite itself refuses a file whose b-tree points to pages that are gone ("database disk image is malformed"), and
Python's ``sqlite3`` has no ``.recover``. This reader follows the file format (https://sqlite.org/fileformat.html):
it visits every whole page of the file, and reads the cells of every table-leaf page, wherever the tree that led
to it was cut. Pages on the freelist are left out (when the freelist can be read); a row whose overflow chain
runs into a missing or malformed page is left out too. What a row means is for the caller to decide.
"""

from __future__ import annotations

import mmap
import pathlib
import struct
from collections.abc import Iterator
from dataclasses import dataclass

HEADER = b"SQLite format 3\x00"
_TABLE_LEAF = 0x0D
_TABLE_INTERIOR = 0x05
_INDEX_LEAF = 0x0A
_INDEX_INTERIOR = 0x02
_ENCODINGS = {1: "utf-8", 2: "utf-16-le", 3: "utf-16-be"}
Value = int | float | str | bytes | None


class PageFormatError(ValueError):
    """A page, cell or record does not follow the SQLite file format."""


@dataclass(frozen=True)
class Row:
    """One cell of a table-leaf page.

    :param page: the page it was read from (1-based)
    :param rowid: its rowid (an ``INTEGER PRIMARY KEY`` column is stored as NULL and holds this value)
    :param values: the record's values, in column order
    :param cell: where the cell starts in its page (bytes)
    :param cell_end: where its part on this page ends (its overflow pages aside)
    """

    page: int
    rowid: int
    values: tuple[Value, ...]
    cell: int = 0
    cell_end: int = 0


def _varint(data: bytes | mmap.mmap, offset: int) -> tuple[int, int]:
    """(value, offset after it) of the SQLite varint at ``offset``."""
    value = 0
    for index in range(9):
        if offset + index >= len(data):
            raise PageFormatError("a varint runs past the end of its page")
        byte = data[offset + index]
        if index == 8:
            return (value << 8) | byte, offset + 9
        value = (value << 7) | (byte & 0x7F)
        if byte < 0x80:
            return value, offset + index + 1
    raise AssertionError("unreachable")


class SQLitePages:
    """The whole pages of an SQLite file, and the rows of its table-leaf pages.

    :param path: the file; only read
    :raises PageFormatError: when it does not start with an SQLite header
    """

    def __init__(self, path: str | pathlib.Path, page_size_if_damaged: int | None = None) -> None:
        self.path = pathlib.Path(path)
        with open(self.path, "rb") as file:
            header = file.read(100)
            size = self.path.stat().st_size
            intact = len(header) == 100 and header.startswith(HEADER)
            if not intact and page_size_if_damaged is None:
                raise PageFormatError(f"{self.path} is not an SQLite database")
            if size == 0:
                raise PageFormatError(f"{self.path} is empty")
            self._data = mmap.mmap(file.fileno(), size, access=mmap.ACCESS_READ)
        page_size = struct.unpack(">H", header[16:18])[0] if intact else 0
        self.page_size = 65536 if page_size == 1 else page_size
        self.header_damaged = not intact or self.page_size < 512 or bool(self.page_size & (self.page_size - 1))
        """The header is not an SQLite header: pages are read as ``page_size_if_damaged`` bytes, none as free."""
        if self.header_damaged:
            if page_size_if_damaged is None:
                raise PageFormatError(f"{self.path}: page size {self.page_size} in the header is not a power of two >= 512")
            self.page_size, header = page_size_if_damaged, bytes(100)
        self.usable_size = self.page_size - header[20]
        self.encoding = _ENCODINGS.get(struct.unpack(">I", header[56:60])[0], "utf-8")
        self.n_pages = size // self.page_size
        """Pages wholly in the file (a last page cut short is not counted)."""
        header_pages, counter, valid_for = struct.unpack(">I", header[28:32])[0], header[24:28], header[92:96]
        self.expected_pages = header_pages if header_pages and counter == valid_for else None
        """Pages the header says the database has (``None`` when the header does not say)."""
        self._freelist = self._free_pages(struct.unpack(">I", header[32:36])[0])
        self.n_bad_cells = 0
        """Cells passed over so far because they do not parse."""

    def close(self) -> None:
        self._data.close()

    def __enter__(self) -> SQLitePages:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def page(self, number: int) -> bytes:
        """The bytes of page ``number`` (1-based).

        :raises PageFormatError: when that page is not wholly in the file
        """
        if not 1 <= number <= self.n_pages:
            raise PageFormatError(f"page {number} is not in the file ({self.n_pages} whole pages)")
        start = (number - 1) * self.page_size
        return self._data[start : start + self.page_size]

    def _free_pages(self, trunk: int) -> set[int]:
        """Pages on the freelist (their content is stale); what can be read of it."""
        free: set[int] = set()
        while trunk and trunk not in free:
            try:
                data = self.page(trunk)
            except PageFormatError:
                break
            free.add(trunk)
            (next_trunk, n_leaves) = struct.unpack(">II", data[:8])
            n_leaves = min(n_leaves, (self.usable_size - 8) // 4)
            free.update(struct.unpack(f">{n_leaves}I", data[8 : 8 + 4 * n_leaves]))
            trunk = next_trunk
        return free

    # ----------------------------------------------------------------------------------------------- rows
    def rows(self) -> Iterator[Row]:
        """Every readable row of every table-leaf page not on the freelist, page after page."""
        for number, data, cell in self._cells((_TABLE_LEAF,)):
            try:
                size, offset = _varint(data, cell)
                rowid, offset = _varint(data, offset)
                values = self._payload(data, offset, size, index=False)
            except (PageFormatError, struct.error, UnicodeDecodeError):
                self.n_bad_cells += 1
                continue
            local = self._local(size, index=False)
            end = offset + local + (4 if local < size else 0)
            yield Row(number, rowid - (1 << 64) if rowid >= 1 << 63 else rowid, values, cell, end)

    def index_entries(self) -> Iterator[tuple[Value, ...]]:
        """The records of every index page (leaf or interior) not on the freelist: indexed values, then rowid."""
        for _, data, offset in self._cells((_INDEX_LEAF, _INDEX_INTERIOR)):
            try:
                size, offset = _varint(data, offset)
                yield self._payload(data, offset, size, index=True)
            except (PageFormatError, struct.error, UnicodeDecodeError):
                self.n_bad_cells += 1

    def _cells(self, kinds: tuple[int, ...]) -> Iterator[tuple[int, bytes, int]]:
        """(page number, page, offset of the cell's payload size) of every cell of the pages of ``kinds``.

        Cells whose pointer lies outside the page are passed over and counted in :attr:`n_bad_cells`.
        """
        for number in range(1, self.n_pages + 1):
            if number in self._freelist:
                continue
            data = self.page(number)
            start = 100 if number == 1 else 0
            kind = data[start]
            if kind not in kinds:
                continue
            n_cells = struct.unpack(">H", data[start + 3 : start + 5])[0]
            header = 12 if kind in (_INDEX_INTERIOR, _TABLE_INTERIOR) else 8
            for index in range(n_cells):
                pointer = start + header + 2 * index
                if pointer + 2 > self.usable_size:
                    self.n_bad_cells += n_cells - index
                    break
                offset = struct.unpack(">H", data[pointer : pointer + 2])[0] + (4 if kind == _INDEX_INTERIOR else 0)
                if not start + header <= offset < self.usable_size:
                    self.n_bad_cells += 1
                    continue
                yield number, data, offset

    def _local(self, size: int, index: bool) -> int:
        """How many bytes of a ``size``-byte payload lie on the cell's own page (the rest overflows)."""
        usable = self.usable_size
        max_local = (usable - 12) * 64 // 255 - 23 if index else usable - 35
        if size <= max_local:
            return size
        min_local = (usable - 12) * 32 // 255 - 23
        local = min_local + (size - min_local) % (usable - 4)
        return local if local <= max_local else min_local

    def _payload(self, data: bytes, offset: int, size: int, index: bool) -> tuple[Value, ...]:
        """The record of a cell whose ``size``-byte payload starts at ``offset``, following its overflow chain.

        :raises PageFormatError: when the cell or its chain does not parse (the caller passes it over)
        """
        usable = self.usable_size
        local = self._local(size, index)
        if offset + local + (4 if local < size else 0) > usable:
            raise PageFormatError("a cell runs past the end of its page")
        payload = bytearray(data[offset : offset + local])
        if local < size:
            (overflow,) = struct.unpack(">I", data[offset + local : offset + local + 4])
            seen: set[int] = set()
            while len(payload) < size:
                if overflow in seen or overflow in self._freelist:
                    raise PageFormatError("an overflow chain loops or runs into the freelist")
                seen.add(overflow)
                page = self.page(overflow)
                payload += page[4 : min(usable, 4 + size - len(payload))]
                (overflow,) = struct.unpack(">I", page[:4])
        return self._record(bytes(payload))

    def _record(self, payload: bytes) -> tuple[Value, ...]:
        header_size, offset = _varint(payload, 0)
        if not 1 <= header_size <= len(payload):
            raise PageFormatError("a record header runs past its payload")
        types = []
        while offset < header_size:
            serial_type, offset = _varint(payload, offset)
            types.append(serial_type)
        values: list[Value] = []
        body = header_size
        for serial_type in types:
            value, body = self._value(payload, body, serial_type)
            values.append(value)
        if body != len(payload):
            raise PageFormatError("a record's values do not fill its payload")
        return tuple(values)

    def _value(self, payload: bytes, offset: int, serial_type: int) -> tuple[Value, int]:
        sizes = {1: 1, 2: 2, 3: 3, 4: 4, 5: 6, 6: 8}
        if serial_type == 0:
            return None, offset
        if serial_type in sizes:
            end = offset + sizes[serial_type]
            if end > len(payload):
                raise PageFormatError("an integer runs past its record")
            return int.from_bytes(payload[offset:end], "big", signed=True), end
        if serial_type == 7:
            if offset + 8 > len(payload):
                raise PageFormatError("a float runs past its record")
            return struct.unpack(">d", payload[offset : offset + 8])[0], offset + 8
        if serial_type in (8, 9):
            return serial_type - 8, offset
        if serial_type >= 12:
            length = (serial_type - 12) // 2
            end = offset + length
            if end > len(payload):
                raise PageFormatError("a string or blob runs past its record")
            raw = payload[offset:end]
            return (raw if serial_type % 2 == 0 else raw.decode(self.encoding)), end
        raise PageFormatError(f"reserved serial type {serial_type}")
