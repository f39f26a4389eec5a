"""Hand a labeler to a model through ``learn(callback=...)`` or rl-zoo3's ``callback:`` YAML key."""

from __future__ import annotations

from stable_baselines3.common.callbacks import BaseCallback

from sb3_icopro.labels.types import Labeler


class LabelerCallback(BaseCallback):
    """Sets ``model.labeler`` when training starts.

    :param labeler: the labeler the model should query
    :param verbose: verbosity level
    """

    def __init__(self, labeler: Labeler, verbose: int = 0) -> None:
        super().__init__(verbose)
        if not isinstance(labeler, Labeler):
            raise TypeError(f"LabelerCallback needs a Labeler, got {type(labeler).__name__}")
        self.labeler = labeler

    def _init_callback(self) -> None:
        if not hasattr(self.model, "labeler"):
            raise TypeError(f"{type(self.model).__name__} does not take a labeler")
        self.model.labeler = self.labeler  # type: ignore[attr-defined]

    def _on_step(self) -> bool:
        return True
