"""ICoPro learns a Q-network exactly like DQN's, so it uses DQN's policies."""

from stable_baselines3.dqn.policies import CnnPolicy, MlpPolicy, MultiInputPolicy

__all__ = ["CnnPolicy", "MlpPolicy", "MultiInputPolicy"]
