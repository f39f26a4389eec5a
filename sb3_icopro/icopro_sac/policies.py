"""ICoProSAC learns an actor and twin critics exactly like SAC's, so it uses SAC's policies."""

from stable_baselines3.sac.policies import CnnPolicy, MlpPolicy, MultiInputPolicy

__all__ = ["CnnPolicy", "MlpPolicy", "MultiInputPolicy"]
