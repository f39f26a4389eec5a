"""Scripted experts that need no training: policies and, through :class:`~sb3_icopro.labelers.OracleLabeler`,
simulated labelers."""

from sb3_icopro.experts.base import ScriptedExpert
from sb3_icopro.experts.cartpole import CartPoleExpert
from sb3_icopro.experts.freeway import FreewayExpert, FreewayGeometry
from sb3_icopro.experts.highway import HighwayExpert, KinematicsLayout
from sb3_icopro.experts.highway_continuous import HighwayContinuousExpert
from sb3_icopro.experts.pendulum import PendulumExpert
from sb3_icopro.experts.pong import PongExpert, PongGeometry
from sb3_icopro.experts.ram import RamExpert

__all__ = [
    "CartPoleExpert",
    "FreewayExpert",
    "FreewayGeometry",
    "HighwayContinuousExpert",
    "HighwayExpert",
    "KinematicsLayout",
    "PendulumExpert",
    "PongExpert",
    "PongGeometry",
    "RamExpert",
    "ScriptedExpert",
]
