"""Proxy rewards keep the true reward; both returns are logged; highway presets and the Atari factory."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import A2C, DQN
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import load_results
from stable_baselines3.common.vec_env import DummyVecEnv

import sb3_icopro.envs  # noqa: F401  (registers the ids)
from sb3_icopro.callbacks import TrueRewardEvalCallback, TrueRewardLoggerCallback, evaluate_true_reward
from sb3_icopro.envs import (
    PROXY_EPISODE_RETURN_KEY,
    PROXY_RETURN_KEY,
    TRUE_EPISODE_RETURN_KEY,
    TRUE_REWARD_KEY,
    ProxyRewardWrapper,
    TrueRewardMonitor,
    sign_reward,
    true_reward_monitors,
)
from sb3_icopro.envs.highway import HIGHWAY_REWARDS, TRUE_REWARD_PRESET, LinearReward, make_highway_env, reward_features
from sb3_icopro.experts import CartPoleExpert

CARTPOLE = "sb3_icopro/CartPoleZeroProxy-v1"


# ----------------------------------------------------------------------------------------------- proxy wrapper
class _Counting(gym.Env):
    """Reward t at step t (1-based); the episode ends after 4 steps."""

    observation_space = gym.spaces.Box(-1, 1, (1,))
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        return np.zeros(1, dtype=np.float32), float(self.t), self.t == 4, False, {}


def test_proxy_wrapper_keeps_true_reward_and_both_returns():
    env = ProxyRewardWrapper(_Counting(), lambda obs, action, true_reward, *_: -2.0 * true_reward)
    env.reset()
    seen = [env.step(0) for _ in range(4)]
    assert [step[1] for step in seen] == [-2.0, -4.0, -6.0, -8.0]
    assert [step[4][TRUE_REWARD_KEY] for step in seen] == [1.0, 2.0, 3.0, 4.0]
    assert all(TRUE_EPISODE_RETURN_KEY not in step[4] for step in seen[:3])
    assert seen[-1][4][TRUE_EPISODE_RETURN_KEY] == 10.0
    assert seen[-1][4][PROXY_EPISODE_RETURN_KEY] == -20.0
    env.reset()
    assert env.step(0)[4][TRUE_REWARD_KEY] == 1.0 and env.step(0)[4][TRUE_REWARD_KEY] == 2.0


def test_sign_reward():
    assert [sign_reward(None, 0, r) for r in (-7.0, 0.0, 0.5, 300.0)] == [-1.0, 0.0, 1.0, 1.0]


def test_cartpole_zero_proxy_id():
    env = gym.make(CARTPOLE)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(0)
    assert reward == 0.0 and info[TRUE_REWARD_KEY] == 1.0


def test_training_logs_true_and_proxy_returns(recording_logger):
    logger, writer = recording_logger
    env = make_vec_env(CARTPOLE, n_envs=2, seed=0)
    model = DQN("MlpPolicy", env, learning_starts=10_000, seed=0)
    model.set_logger(logger)
    model.learn(400, callback=TrueRewardLoggerCallback(), log_interval=1)
    true_means, sb3_means = writer.values("rollout/ep_true_rew_mean"), writer.values("rollout/ep_rew_mean")
    assert len(true_means) == len(sb3_means) > 3
    # CartPole's true return is the episode length; the Monitor above the proxy sees the proxy return (0).
    assert true_means == pytest.approx(writer.values("rollout/ep_len_mean"))
    assert set(sb3_means) == {0.0} and set(writer.values("rollout/ep_proxy_rew_mean")) == {0.0}


def test_true_returns_logged_by_on_policy_algorithms(recording_logger):
    logger, writer = recording_logger
    model = A2C("MlpPolicy", make_vec_env(CARTPOLE, n_envs=2, seed=0), n_steps=50, seed=0)
    model.set_logger(logger)
    model.learn(300, callback=TrueRewardLoggerCallback(), log_interval=1)
    assert writer.values("rollout/ep_true_rew_mean") == pytest.approx(writer.values("rollout/ep_len_mean"))


def test_true_reward_monitor_counts_the_true_return(tmp_path):
    env = TrueRewardMonitor(gym.make(CARTPOLE), filename=str(tmp_path / "0"))
    env.reset(seed=0)
    rewards, done, info = [], False, {}
    while not done:
        _, reward, terminated, truncated, info = env.step(0)
        rewards.append(reward)
        done = terminated or truncated
    env.close()
    # The agent still gets the proxy; the episode's record is the true return (CartPole: its length).
    assert set(rewards) == {0.0}
    assert info["episode"]["r"] == info["episode"]["l"] == len(rewards) and info["episode"][PROXY_RETURN_KEY] == 0.0
    assert env.get_episode_rewards() == [len(rewards)]
    (row,) = load_results(str(tmp_path)).to_dict("records")
    assert row["r"] == row["l"] == len(rewards) and row[PROXY_RETURN_KEY] == 0.0


def test_true_reward_monitor_without_a_proxy_below_counts_the_reward(tmp_path):
    env = TrueRewardMonitor(_Counting(), filename=str(tmp_path / "0"))
    env.reset()
    for _ in range(4):
        _, _, _, _, info = env.step(0)
    assert info["episode"]["r"] == 1 + 2 + 3 + 4 and PROXY_RETURN_KEY not in info["episode"]
    env.close()
    assert np.isnan(load_results(str(tmp_path))[PROXY_RETURN_KEY][0])


def test_true_reward_monitors_replace_the_monitor_of_make_vec_env(tmp_path):
    with true_reward_monitors():
        env = make_vec_env(CARTPOLE, n_envs=2, seed=0, monitor_dir=str(tmp_path))
    assert all(env.env_is_wrapped(TrueRewardMonitor))
    assert not any(make_vec_env(CARTPOLE, n_envs=1).env_is_wrapped(TrueRewardMonitor))  # SB3's own again after
    env.reset()
    for _ in range(60):
        env.step(np.zeros(2, dtype=np.int64))
    env.close()
    frame = load_results(str(tmp_path))
    assert len(frame) > 2 and (frame["r"] == frame["l"]).all() and (frame[PROXY_RETURN_KEY] == 0).all()


def test_evaluation_reports_true_reward(recording_logger, tmp_path):
    logger, writer = recording_logger
    with true_reward_monitors():
        eval_env = make_vec_env(CARTPOLE, n_envs=1, seed=1)
    callback = TrueRewardEvalCallback(eval_env, n_eval_episodes=3, eval_freq=100, log_path=str(tmp_path), verbose=0)
    model = DQN("MlpPolicy", make_vec_env(CARTPOLE, seed=0), learning_starts=10_000, seed=0)
    model.set_logger(logger)
    model.learn(200, callback=callback)
    # SB3's own keys are the true return (CartPole: the episode length); the proxy (0) is beside it.
    assert writer.values("eval/mean_reward") == pytest.approx(writer.values("eval/mean_ep_length"))
    assert writer.values("eval/mean_true_reward") == writer.values("eval/mean_reward")
    assert writer.values("eval/mean_proxy_reward") == [0.0, 0.0]
    assert callback.best_mean_reward == max(writer.values("eval/mean_reward")) > 0
    saved = np.load(tmp_path / "evaluations.npz")
    assert list(saved["timesteps"]) == [100, 200]
    assert np.array_equal(saved["results"], saved["ep_lengths"]) and saved["results"].shape == (2, 3)
    assert np.array_equal(saved["proxy_results"], np.zeros((2, 3)))


@pytest.mark.parametrize("monitored", [True, False])
def test_evaluation_refuses_an_env_that_counts_the_proxy(monitored):
    # SB3's Monitor above the proxy counts the proxy return; without a Monitor, evaluate_policy sums the proxy.
    eval_env = make_vec_env(CARTPOLE, n_envs=1, seed=1) if monitored else DummyVecEnv([lambda: gym.make(CARTPOLE)])
    callback = TrueRewardEvalCallback(eval_env, n_eval_episodes=1, eval_freq=50, verbose=0, warn=False)
    model = DQN("MlpPolicy", make_vec_env(CARTPOLE, seed=0), learning_starts=10_000, seed=0)
    with pytest.raises(ValueError, match="TrueRewardMonitor"):
        model.learn(50, callback=callback)
    assert callback.best_mean_reward == -np.inf  # refused before choosing a best model


def test_evaluate_true_reward_helper():
    result = evaluate_true_reward(CartPoleExpert(), make_vec_env(CARTPOLE, seed=0), n_eval_episodes=2)
    assert list(result.true_returns) == [500.0, 500.0]
    assert list(result.proxy_returns) == [0.0, 0.0] and list(result.episode_rewards) == [0.0, 0.0]
    assert result.mean_true_reward == 500.0


# ----------------------------------------------------------------------------------------------------- highway
# Hand computations. State A: middle of 3 lanes (right_lane 0.5), 23 m/s (high_speed (23-21)/4 = 0.5), LANE_LEFT.
# State B: crashed on the right lane, 19 m/s (low_speed), IDLE.
HAND = {
    # raw 0.1*0.5 + 0.4*0.5 - 0.05 = 0.2 on [-1.15, 0.5];  raw -1 + 0.1 - 0.1 = -1 on [-1.15, 0.5]
    "default": (-1 + 2 * (0.2 + 1.15) / 1.65, -1 + 2 * (-1.0 + 1.15) / 1.65),
    # raw 1.5*0.5 + 0.2 = 0.95 on [-2.2, 1.7];  raw -1.7 - 0.5 = -2.2, the bottom of the range
    "lane_change": (-1 + 2 * (0.95 + 2.2) / 3.9, -1.0),
    # not normalised: 0 unless crashed
    "sparse": (0.0, -1.0),
    # raw 0.2 on [-0.15, 0.5];  raw 0.1 - 0.1 = 0
    "no_collision": (-1 + 2 * (0.2 + 0.15) / 0.65, -1 + 2 * (0.0 + 0.15) / 0.65),
}


@pytest.fixture(scope="module")
def highway_fast():
    env = make_highway_env(proxy="lane_change", fast=True)
    env.reset(seed=0)
    return env


def _set_state(env, lane: int, speed: float, crashed: bool) -> None:
    vehicle = env.unwrapped.vehicle
    vehicle.lane_index = vehicle.target_lane_index = ("0", "1", lane)
    vehicle.speed, vehicle.heading, vehicle.crashed = speed, 0.0, crashed


def test_highway_spaces(highway_fast):
    assert highway_fast.observation_space.shape == (35,)
    assert highway_fast.action_space == gym.spaces.Discrete(5)
    assert list(highway_fast.unwrapped.action_type.target_speeds) == list(range(19, 31))


def test_highway_features_on_constructed_states(highway_fast):
    _set_state(highway_fast, lane=1, speed=23.0, crashed=False)
    assert reward_features(highway_fast.unwrapped, action=0) == {
        "collision": 0.0,
        "non_collision": 1.0,
        "right_lane": 0.5,
        "high_speed": 0.5,
        "low_speed": 0.0,
        "lane_change": 1.0,
        "on_road": 1.0,
    }
    _set_state(highway_fast, lane=2, speed=19.0, crashed=True)
    features = reward_features(highway_fast.unwrapped, action=1)
    assert (features["collision"], features["right_lane"], features["high_speed"], features["low_speed"]) == (1, 1, 0, 1)
    assert features["lane_change"] == 0.0


@pytest.mark.parametrize("preset", sorted(HAND))
def test_highway_preset_rewards_match_hand_computation(highway_fast, preset):
    reward = HIGHWAY_REWARDS[preset]
    for (lane, speed, crashed, action), expected in zip([(1, 23.0, False, 0), (2, 19.0, True, 1)], HAND[preset], strict=True):
        _set_state(highway_fast, lane, speed, crashed)
        assert reward(reward_features(highway_fast.unwrapped, action)) == pytest.approx(expected)
    off_road = dict(reward_features(highway_fast.unwrapped, 0), on_road=0.0)
    assert reward(off_road) == 0.0


def test_every_preset_is_hand_checked_and_documented():
    assert set(HAND) == set(HIGHWAY_REWARDS) and TRUE_REWARD_PRESET == "default"
    assert all(reward.note for reward in HIGHWAY_REWARDS.values())


def test_linear_reward_needs_a_weight():
    with pytest.raises(ValueError, match="non-zero"):
        LinearReward()


def test_highway_step_reports_true_and_proxy_rewards():
    env = gym.make("sb3_icopro/HighwayFastProxy-v0", proxy="no_collision")
    env.reset(seed=0)
    for action in (0, 3, 1):
        _, reward, _, _, info = env.step(action)
        features = info["reward_features"]
        assert info[TRUE_REWARD_KEY] == pytest.approx(HIGHWAY_REWARDS["default"](features))
        assert reward == pytest.approx(HIGHWAY_REWARDS["no_collision"](features))
        assert features["lane_change"] == float(action == 0)


def test_highway_reference_setting():
    env = gym.make("sb3_icopro/HighwayProxy-v0")
    config = env.unwrapped.config
    assert (config["lanes_count"], config["vehicles_count"], config["duration"]) == (5, 40, 50)
    assert (config["policy_frequency"], config["simulation_frequency"], config["vehicles_density"]) == (1, 5, 1)
    assert config["observation"]["features"] == ["presence", "x", "y", "vx", "vy", "cos_h", "sin_h"]
    assert env.observation_space.shape == (35,)
    assert env.reset(seed=0)[0].shape == (35,)


# ------------------------------------------------------------------------------------------------------- Atari
def test_atari_factory_spaces_and_raw_score():
    from sb3_icopro.envs.atari import make_atari_env, make_atari_vec_env

    env = make_atari_env("MsPacmanNoFrameskip-v4")
    assert env.observation_space == gym.spaces.Box(0, 255, (84, 84, 1), np.uint8)
    assert env.action_space == gym.spaces.Discrete(9)
    env.reset(seed=0)
    env.action_space.seed(0)
    raw, episode_ends = [], 0
    while True:
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert obs.shape == (84, 84, 1)
        assert reward == np.sign(info[TRUE_REWARD_KEY])
        raw.append(info[TRUE_REWARD_KEY])
        if terminated or truncated:
            episode_ends += 1
            if TRUE_EPISODE_RETURN_KEY in info:
                break
            env.reset()
    assert max(raw) > 1  # pellets are worth 10 points: the raw score is kept, not clipped
    assert episode_ends > 1  # lives lost ended episodes; only the game over reports the game's score
    assert info[TRUE_EPISODE_RETURN_KEY] == sum(raw) > 0

    vec_env = make_atari_vec_env("MsPacmanNoFrameskip-v4", n_envs=2, seed=0, training=False)
    assert vec_env.observation_space.shape == (84, 84, 4)
    assert vec_env.reset().shape == (2, 84, 84, 4)


def test_atari_ram_in_info():
    from sb3_icopro.envs.atari import make_atari_env

    env = make_atari_env("PongNoFrameskip-v4", ram_in_info=True)
    env.reset(seed=0)
    obs, _, _, _, info = env.step(0)
    assert obs.shape == (84, 84, 1)
    assert info["ram"].shape == (128,) and info["ram"].dtype == np.uint8


@pytest.mark.parametrize("fast", [True, False])
def test_labeler_config_is_the_env_config_with_true_reward_weights(fast):
    from sb3_icopro.envs.highway import labeler_config

    config, env_config = labeler_config(fast), make_highway_env(fast=fast).unwrapped.config
    for key in ("lanes_count", "vehicles_count", "duration", "observation", "action", "policy_frequency"):
        assert config[key] == env_config[key]
    true = HIGHWAY_REWARDS[TRUE_REWARD_PRESET]
    assert (config["collision_reward"], config["high_speed_reward"], config["lane_change_reward"]) == (
        true.collision,
        true.high_speed,
        true.lane_change,
    )
    assert config["reward_speed_range"] == [21.0, 25.0]
