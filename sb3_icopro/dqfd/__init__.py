from sb3_icopro.dqfd.dqfd import DQfD
from sb3_icopro.icopro.policies import CnnPolicy, MlpPolicy, MultiInputPolicy

__all__ = ["CnnPolicy", "DQfD", "MlpPolicy", "MultiInputPolicy"]
