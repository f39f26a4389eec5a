from sb3_icopro.icopro.policies import CnnPolicy, MlpPolicy, MultiInputPolicy
from sb3_icopro.pvp.pvp import PVP, pvp_loss
from sb3_icopro.pvp.pvp_td3 import PVPTD3

__all__ = ["PVP", "PVPTD3", "CnnPolicy", "MlpPolicy", "MultiInputPolicy", "pvp_loss"]
