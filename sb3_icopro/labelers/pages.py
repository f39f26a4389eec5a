"""The page reader of SQLite files, re-exported from the labels data layer where it lives
(:mod:`sb3_icopro.labels.pages`)."""

from sb3_icopro.labels.pages import HEADER, PageFormatError, Row, SQLitePages, Value

__all__ = ["HEADER", "PageFormatError", "Row", "SQLitePages", "Value"]
