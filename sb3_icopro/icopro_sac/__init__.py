from sb3_icopro.icopro_sac.icopro_sac import ICoProSAC
from sb3_icopro.icopro_sac.policies import CnnPolicy, MlpPolicy, MultiInputPolicy

__all__ = ["CnnPolicy", "ICoProSAC", "MlpPolicy", "MultiInputPolicy"]
