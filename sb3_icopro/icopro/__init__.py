from sb3_icopro.icopro.icopro import ICoPro
from sb3_icopro.icopro.policies import CnnPolicy, MlpPolicy, MultiInputPolicy

__all__ = ["CnnPolicy", "ICoPro", "MlpPolicy", "MultiInputPolicy"]
