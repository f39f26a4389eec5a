"""Scripted experts that need no training."""

from sb3_icopro.experts.base import ScriptedExpert
from sb3_icopro.experts.cartpole import CartPoleExpert

__all__ = ["CartPoleExpert", "ScriptedExpert"]
