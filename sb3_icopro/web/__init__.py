"""Labeling by a person in a browser: :class:`WebLabeler` shows the queries on a local page and waits for answers.

Needs the ``web`` extra (FastAPI, uvicorn). See docs/web_labeling.md. The app depends on the labelers and the
label store, never the reverse.
"""

from sb3_icopro.web.labeler import WebLabeler
from sb3_icopro.web.state import LabelingInterrupted

__all__ = ["LabelingInterrupted", "WebLabeler"]
