"""Scripted experts that need no training: policies and, through :class:`~sb3_icopro.labelers.OracleLabeler`,
simulated labelers."""

from sb3_icopro.experts.base import ScriptedExpert
from sb3_icopro.experts.cartpole import CartPoleExpert
from sb3_icopro.experts.freeway import FreewayExpert, FreewayGeometry
from sb3_icopro.experts.highway import HighwayExpert, KinematicsLayout
from sb3_icopro.experts.highway_continuous import HighwayContinuousExpert
from sb3_icopro.experts.minatar import BreakoutExpert, MinAtarExpert, MinAtarFreewayExpert, SpaceInvadersExpert
from sb3_icopro.experts.minatar_hunt import AsterixExpert, SeaquestExpert
from sb3_icopro.experts.pendulum import PendulumExpert
from sb3_icopro.experts.pong import PongExpert, PongGeometry
from sb3_icopro.experts.ram import RamExpert

MINATAR_EXPERTS: dict[str, type[MinAtarExpert]] = {
    "asterix": AsterixExpert,
    "breakout": BreakoutExpert,
    "freeway": MinAtarFreewayExpert,
    "seaquest": SeaquestExpert,
    "space_invaders": SpaceInvadersExpert,
}
"""MinAtar game (``sb3_icopro.envs.minatar.GAMES``) -> its scripted expert."""

__all__ = [
    "MINATAR_EXPERTS",
    "AsterixExpert",
    "BreakoutExpert",
    "CartPoleExpert",
    "FreewayExpert",
    "FreewayGeometry",
    "HighwayContinuousExpert",
    "HighwayExpert",
    "KinematicsLayout",
    "MinAtarExpert",
    "MinAtarFreewayExpert",
    "PendulumExpert",
    "PongExpert",
    "PongGeometry",
    "RamExpert",
    "ScriptedExpert",
    "SeaquestExpert",
    "SpaceInvadersExpert",
]
