"""The labels data layer: what crosses module boundaries (queries, corrections, the labeler contract).

The store (:mod:`sb3_icopro.labels.store`), its row format (:mod:`sb3_icopro.labels.rows`), its answer journal
(:mod:`sb3_icopro.labels.journal`), its checks on opening (:mod:`sb3_icopro.labels.opening`,
:mod:`sb3_icopro.labels.integrity`), its salvage (:mod:`sb3_icopro.labels.salvage`) and page reader
(:mod:`sb3_icopro.labels.pages`) live here too, imported only by those who use them: importing this package loads
none of them.
"""

from sb3_icopro.labels.types import (
    Action,
    Correction,
    InvalidCorrectionError,
    Labeler,
    LabelSink,
    Observation,
    Query,
    is_continuous,
    observation_length,
    validate_corrections,
)

__all__ = [
    "Action",
    "Correction",
    "InvalidCorrectionError",
    "LabelSink",
    "Labeler",
    "Observation",
    "Query",
    "is_continuous",
    "observation_length",
    "validate_corrections",
]
