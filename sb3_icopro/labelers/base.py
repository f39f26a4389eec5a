"""The labeler contract, re-exported from the labels data layer (:mod:`sb3_icopro.labels.types`) where it lives."""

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
