from sb3_icopro.icopro.policies import CnnPolicy, MlpPolicy, MultiInputPolicy
from sb3_icopro.pvp.pvp import PVP, pvp_loss

__all__ = ["PVP", "CnnPolicy", "MlpPolicy", "MultiInputPolicy", "pvp_loss"]
