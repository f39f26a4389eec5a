"""sb3-icopro: ICoPro (imperfect corrective actions + proxy rewards) for Stable-Baselines3."""

import os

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
from sb3_icopro.labelers import Correction, Labeler, LabelerCallback, OracleLabeler, Query
from sb3_icopro.pvp import PVP, PVPTD3
from sb3_icopro.rlif import RLIF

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
