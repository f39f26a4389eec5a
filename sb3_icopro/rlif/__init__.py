from sb3_icopro.icopro.policies import CnnPolicy, MlpPolicy, MultiInputPolicy
from sb3_icopro.rlif.rlif import RLIF

__all__ = ["RLIF", "CnnPolicy", "MlpPolicy", "MultiInputPolicy"]
