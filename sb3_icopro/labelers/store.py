"""The label store, re-exported from the labels data layer where it lives (:mod:`sb3_icopro.labels.store`, its
rows :mod:`sb3_icopro.labels.rows`); :func:`load_labels` lives beside the labeled buffer."""

from sb3_icopro.common.labeled_buffer import load_labels
from sb3_icopro.labels.rows import (
    SCHEMA_NAME,
    SCHEMA_VERSION,
    VECTOR_DTYPE,
    action_shape_of,
    answer_checksum,
    decode_answer,
    decode_array,
    decode_vectors,
)
from sb3_icopro.labels.store import LabelStore, LabelStoreConflictError, LabelStoreCorruptError, LabelStoreError
from sb3_icopro.labels.types import StoredAnswer, StoredLabel
from sb3_icopro.labels.writers import InterruptedWrite

__all__ = [
    "SCHEMA_NAME",
    "SCHEMA_VERSION",
    "VECTOR_DTYPE",
    "InterruptedWrite",
    "LabelStore",
    "LabelStoreConflictError",
    "LabelStoreCorruptError",
    "LabelStoreError",
    "StoredAnswer",
    "StoredLabel",
    "action_shape_of",
    "answer_checksum",
    "decode_answer",
    "decode_array",
    "decode_vectors",
    "load_labels",
]
