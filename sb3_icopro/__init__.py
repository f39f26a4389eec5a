"""sb3-icopro: ICoPro (imperfect corrective actions + proxy rewards) for Stable-Baselines3."""

import os

from sb3_icopro.common.labeled_buffer import LabeledBuffer
from sb3_icopro.icopro import ICoPro
from sb3_icopro.labelers import Correction, Labeler, LabelerCallback, OracleLabeler, Query

with open(os.path.join(os.path.dirname(__file__), "version.txt")) as file_handler:
    __version__ = file_handler.read().strip()

__all__ = ["Correction", "ICoPro", "LabeledBuffer", "Labeler", "LabelerCallback", "OracleLabeler", "Query", "__version__"]
