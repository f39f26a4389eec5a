"""Labelers: where corrective actions come from."""

from sb3_icopro.labelers.callback import LabelerCallback
from sb3_icopro.labelers.imperfect import BudgetedLabeler, LabelerWrapper, NoisyLabeler, PartialLabeler, labels_added_by
from sb3_icopro.labelers.oracle import OracleLabeler, algorithm_class, q_values_of
from sb3_icopro.labelers.recorded import RecordedLabeler
from sb3_icopro.labelers.salvage import SalvageReport
from sb3_icopro.labelers.store import (
    InterruptedWrite,
    LabelStore,
    LabelStoreConflictError,
    LabelStoreCorruptError,
    LabelStoreError,
    StoredAnswer,
    StoredLabel,
    load_labels,
)
from sb3_icopro.labels.types import (
    Correction,
    InvalidCorrectionError,
    Labeler,
    LabelSink,
    Query,
    is_continuous,
    validate_corrections,
)

__all__ = [
    "BudgetedLabeler",
    "Correction",
    "InterruptedWrite",
    "InvalidCorrectionError",
    "LabelSink",
    "LabelStore",
    "LabelStoreConflictError",
    "LabelStoreCorruptError",
    "LabelStoreError",
    "Labeler",
    "LabelerCallback",
    "LabelerWrapper",
    "NoisyLabeler",
    "OracleLabeler",
    "PartialLabeler",
    "Query",
    "RecordedLabeler",
    "SalvageReport",
    "StoredAnswer",
    "StoredLabel",
    "algorithm_class",
    "is_continuous",
    "labels_added_by",
    "load_labels",
    "q_values_of",
    "validate_corrections",
]
