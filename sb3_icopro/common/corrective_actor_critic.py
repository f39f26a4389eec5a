"""The actor-critic family of the corrective loop, now :mod:`sb3_icopro.common.corrective.actor_critic` (this path
keeps working)."""

from sb3_icopro.common.corrective.actor_critic import CorrectiveActorCritic, LabelBatch

__all__ = ["CorrectiveActorCritic", "LabelBatch"]
