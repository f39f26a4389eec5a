"""Labelers: where corrective actions come from."""

from sb3_icopro.labelers.base import (
    Correction,
    InvalidCorrectionError,
    Labeler,
    LabelSink,
    Query,
    validate_corrections,
)
from sb3_icopro.labelers.callback import LabelerCallback
from sb3_icopro.labelers.oracle import OracleLabeler, q_values_of

__all__ = [
    "Correction",
    "InvalidCorrectionError",
    "LabelSink",
    "Labeler",
    "LabelerCallback",
    "OracleLabeler",
    "Query",
    "q_values_of",
    "validate_corrections",
]
