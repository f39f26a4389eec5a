"""sb3-icopro: ICoPro (imperfect corrective actions + proxy rewards) for Stable-Baselines3.

Importing it registers the package's Gymnasium ids (:mod:`sb3_icopro.envs`). The labelers
(:class:`OracleLabeler`, :class:`LabelerCallback`) load on first use, so that the algorithms load no labeler,
expert or label store of their own.
"""

import importlib
import os
from typing import TYPE_CHECKING, Any

import sb3_icopro.envs  # noqa: F401  (registers the sb3_icopro/... ids)
from sb3_icopro.common.labeled_buffer import LabeledBuffer
from sb3_icopro.common.query_selection import (
    DisagreementSelector,
    MixtureSelector,
    NoveltySelector,
    QuerySelector,
    TDErrorSelector,
    UncertaintySelector,
)
from sb3_icopro.dqfd import DQfD
from sb3_icopro.icopro import ICoPro
from sb3_icopro.icopro_sac import ICoProSAC
from sb3_icopro.labels import Correction, Labeler, Query
from sb3_icopro.pvp import PVP, PVPTD3
from sb3_icopro.rlif import RLIF

if TYPE_CHECKING:
    from sb3_icopro.labelers import LabelerCallback, OracleLabeler

_LAZY = {"LabelerCallback": "sb3_icopro.labelers.callback", "OracleLabeler": "sb3_icopro.labelers.oracle"}


def __getattr__(name: str) -> Any:
    """The labelers, imported on first use."""
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'sb3_icopro' has no attribute {name!r}")


with open(os.path.join(os.path.dirname(__file__), "version.txt")) as file_handler:
    __version__ = file_handler.read().strip()

__all__ = [
    "PVP",
    "PVPTD3",
    "RLIF",
    "Correction",
    "DQfD",
    "DisagreementSelector",
    "ICoPro",
    "ICoProSAC",
    "LabeledBuffer",
    "Labeler",
    "LabelerCallback",
    "MixtureSelector",
    "NoveltySelector",
    "OracleLabeler",
    "Query",
    "QuerySelector",
    "TDErrorSelector",
    "UncertaintySelector",
    "__version__",
]
