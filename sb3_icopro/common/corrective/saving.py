"""The labeled buffer's entry inside a saved model's zip archive, beside SB3's own entries."""

from __future__ import annotations

import io
import pathlib
import zipfile

LABELED_BUFFER_ENTRY = "labeled_buffer.npz"


def append_labels(path: str | pathlib.Path | io.BufferedIOBase, data: bytes) -> None:
    """Add ``data`` (the labeled buffer's ``.npz`` bytes) to the zip SB3 has just saved at ``path``."""
    if isinstance(path, str | pathlib.Path):
        path = pathlib.Path(path)
        if path.suffix == "":
            path = path.with_suffix(".zip")
    else:
        path.seek(0)
    with zipfile.ZipFile(path, mode="a") as archive:
        archive.writestr(LABELED_BUFFER_ENTRY, data)


def read_labels(path: str | pathlib.Path | io.BufferedIOBase) -> tuple[bytes | None, str]:
    """The labeled buffer's bytes in the saved model at ``path`` (``None`` when it has none), and where they come
    from, for error messages."""
    if isinstance(path, str | pathlib.Path):
        path = pathlib.Path(path)
        if not path.exists() and path.suffix == "":
            path = path.with_suffix(".zip")
    else:
        path.seek(0)
    with zipfile.ZipFile(path) as archive:
        data = archive.read(LABELED_BUFFER_ENTRY) if LABELED_BUFFER_ENTRY in archive.namelist() else None
    return data, f"{path}:{LABELED_BUFFER_ENTRY}"


__all__ = ["LABELED_BUFFER_ENTRY", "append_labels", "read_labels"]
