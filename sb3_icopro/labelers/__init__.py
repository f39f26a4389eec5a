"""Labelers: where corrective actions come from (and, re-exported, the labels data layer's store and types)."""

from sb3_icopro.common.labeled_buffer import load_labels
from sb3_icopro.labelers.callback import LabelerCallback
from sb3_icopro.labelers.human import (
    BiasedLabeler,
    BoltzmannLabeler,
    InconsistentLabeler,
    LateLabeler,
    SkippingLabeler,
    value_gaps,
)
from sb3_icopro.labelers.imperfect import BudgetedLabeler, LabelerWrapper, NoisyLabeler, PartialLabeler, labels_added_by
from sb3_icopro.labelers.oracle import OracleLabeler, algorithm_class, has_q_values, q_values_of
from sb3_icopro.labelers.recorded import RecordedLabeler
from sb3_icopro.labels.salvage import SalvageReport
from sb3_icopro.labels.store import LabelStore, LabelStoreConflictError, LabelStoreCorruptError, LabelStoreError
from sb3_icopro.labels.types import (
    Correction,
    InvalidCorrectionError,
    Labeler,
    LabelSink,
    Query,
    StoredAnswer,
    StoredLabel,
    is_continuous,
    validate_corrections,
)
from sb3_icopro.labels.writers import InterruptedWrite

__all__ = [
    "BiasedLabeler",
    "BoltzmannLabeler",
    "BudgetedLabeler",
    "Correction",
    "InconsistentLabeler",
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
    "LateLabeler",
    "NoisyLabeler",
    "OracleLabeler",
    "PartialLabeler",
    "Query",
    "RecordedLabeler",
    "SalvageReport",
    "SkippingLabeler",
    "StoredAnswer",
    "StoredLabel",
    "algorithm_class",
    "has_q_values",
    "is_continuous",
    "labels_added_by",
    "load_labels",
    "q_values_of",
    "validate_corrections",
    "value_gaps",
]
