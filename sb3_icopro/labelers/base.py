"""The labeler contract, re-exported from the labels data layer (:mod:`sb3_icopro.labels`) where it lives."""

from sb3_icopro.labels import *  # noqa: F403
from sb3_icopro.labels import __all__ as __all__
