"""Learning tests that could fail: ICoPro must learn the labeler's policy where the proxy reward says nothing."""

import gymnasium as gym
import numpy as np
import pytest
from conftest import cartpole_zero_proxy
from stable_baselines3 import DQN
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from sb3_icopro import ICoPro, OracleLabeler
from sb3_icopro.experts import CartPoleExpert


def expert_states(n_episodes: int, seed: int) -> np.ndarray:
    """Held-out states visited by the expert (never shown to the learner)."""
    expert, env, states = CartPoleExpert(), gym.make("CartPole-v1"), []
    for episode in range(n_episodes):
        obs, _ = env.reset(seed=seed + episode)
        done = False
        while not done:
            states.append(obs)
            obs, _, terminated, truncated, _ = env.step(expert.act(obs, {}))
            done = terminated or truncated
    return np.array(states)


@pytest.mark.slow
def test_icopro_learns_the_labelers_policy_from_a_zero_proxy_and_dqn_does_not():
    expert = CartPoleExpert()
    held_out = expert_states(4, seed=10_000)
    expert_actions = expert.predict(held_out)[0]
    icopro = ICoPro(
        "MlpPolicy",
        cartpole_zero_proxy(),
        labeler=OracleLabeler(expert),
        steps_per_iteration=500,
        segment_length=10,
        queries_per_iteration=10,
        propagation_recent_iterations=10,
        n_steps=5,
        seed=1,
    )
    icopro.learn(6000)
    dqn = DQN("MlpPolicy", cartpole_zero_proxy(), learning_starts=500, seed=1).learn(6000)

    icopro_agreement = np.mean(icopro.predict(held_out, deterministic=True)[0] == expert_actions)
    dqn_agreement = np.mean(dqn.predict(held_out, deterministic=True)[0] == expert_actions)
    icopro_return, _ = evaluate_policy(icopro, Monitor(gym.make("CartPole-v1")), n_eval_episodes=10)
    dqn_return, _ = evaluate_policy(dqn, Monitor(gym.make("CartPole-v1")), n_eval_episodes=10)
    # The expert scores 500. Near the upright state both actions balance the pole, so a learner that balances
    # as well as the expert still disagrees with it on some states (measured: 78-88% over seeds 1-3).
    assert icopro_return >= 450, icopro_return
    assert icopro_agreement >= 0.75, icopro_agreement
    assert dqn_return < 200, dqn_return
    assert dqn_agreement < icopro_agreement - 0.1, (dqn_agreement, icopro_agreement)
    # Few labels were needed: at most one correction per segment, plus the "all good" segments.
    assert icopro.labeled_buffer.n_corrections <= 12 * 10


@pytest.mark.slow
def test_icopro_learns_from_the_expert_under_vec_normalize():
    """With VecNormalize the expert is asked about raw observations (as it plays), the network learns normalised ones.

    Measured over seeds 1-3 (6000 steps, 10 evaluation episodes): 308, 427 and 500; when queries carried normalised
    observations, the expert's labels agreed with its own choices on about 56-60% of states and the returns were 80,
    220 and 173.
    """
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    env = VecNormalize(DummyVecEnv([cartpole_zero_proxy]), norm_reward=False)
    icopro = ICoPro(
        "MlpPolicy",
        env,
        labeler=OracleLabeler(CartPoleExpert()),
        steps_per_iteration=500,
        segment_length=10,
        queries_per_iteration=10,
        propagation_recent_iterations=10,
        n_steps=5,
        seed=1,
    )
    icopro.learn(6000)
    eval_env = VecNormalize(DummyVecEnv([lambda: Monitor(gym.make("CartPole-v1"))]), training=False, norm_reward=False)
    eval_env.obs_rms = env.obs_rms
    icopro_return, _ = evaluate_policy(icopro, eval_env, n_eval_episodes=10)
    assert icopro_return >= 250, icopro_return
