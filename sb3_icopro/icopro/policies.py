"""ICoPro learns a Q-network exactly like DQN's, so it uses DQN's policies (and MinAtar's network on them)."""

from stable_baselines3.dqn.policies import CnnPolicy, MlpPolicy, MultiInputPolicy

from sb3_icopro.common.minatar_policies import DuelingMinAtarCnnPolicy, MinAtarCnnPolicy

__all__ = ["CnnPolicy", "DuelingMinAtarCnnPolicy", "MinAtarCnnPolicy", "MlpPolicy", "MultiInputPolicy"]
