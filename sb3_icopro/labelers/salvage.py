"""Salvaging a label store, re-exported from the labels data layer where it lives (:mod:`sb3_icopro.labels.salvage`)."""

from __future__ import annotations

import pathlib

from sb3_icopro.labels.salvage import SalvageReport
from sb3_icopro.labels.store import LabelStore

__all__ = ["SalvageReport", "salvage_store"]


def salvage_store(source: str | pathlib.Path, destination: str | pathlib.Path) -> SalvageReport:
    """Copy every intact answer of ``source`` into the new store ``destination``: :meth:`LabelStore.salvage`."""
    return LabelStore.salvage(source, destination)
