"""highway-env in the ICoPro reference setting, with a linear feature reward and named proxy presets.

The reward of every preset is ``on_road * lmap(sum_k c_k f_k, [sum of negative c, sum of positive c], [-1, 1])``
over the features of the state after the step:

- ``collision``: 1 when the ego car crashed (the episode then ends), ``non_collision`` = 1 - collision;
- ``right_lane``: lane index / (lanes - 1), 1 on the rightmost lane (the target lane while a change is under way);
- ``high_speed``: forward speed mapped linearly from [21, 25] m/s to [0, 1], clipped;
- ``low_speed``: 1 when the forward speed is under 21 m/s;
- ``lane_change``: 1 when the action was LANE_LEFT or LANE_RIGHT (whether or not a lane was there to change to);
  with continuous actions (:func:`make_highway_continuous_env`), 1 when the step took the car into another lane.

The true reward is the ``"default"`` preset: the reference code's default coefficients, the reward its highway
oracle was trained on. The others are proxies; see :data:`HIGHWAY_REWARDS` for what each gets wrong.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from sb3_icopro.envs.proxy import ProxyRewardWrapper

REWARD_FEATURES_KEY = "reward_features"
FEATURES = ("collision", "non_collision", "right_lane", "high_speed", "low_speed", "lane_change")
# Forward speeds (m/s) over which high_speed goes from 0 to 1; below the lower one, low_speed is 1.
SPEED_RANGE = (21.0, 25.0)
TRUE_REWARD_PRESET = "default"

_FEATURES = ["presence", "x", "y", "vx", "vy", "cos_h", "sin_h"]
_OBSERVATION = {"type": "Kinematics", "vehicles_count": 5, "features": _FEATURES, "absolute": False}
LANE_OFFSET_FEATURES = ("lat_off", "ang_off")
"""highway-env's Kinematics features relative to a vehicle's own lane: lateral offset from its centre (m) and heading
relative to its direction (rad), not normalised."""
_ACTION = {"type": "DiscreteMetaAction", "target_speeds": np.linspace(19, 30, 12).tolist()}

REFERENCE_CONFIG: dict[str, Any] = {
    "observation": _OBSERVATION,
    "action": _ACTION,
    "lanes_count": 5,
    "vehicles_count": 40,
    "duration": 50,
    "policy_frequency": 1,
    "simulation_frequency": 5,
    "vehicles_density": 1,
}
"""highway-v0 as the reference code configures it (50 decisions an episode)."""

FAST_CONFIG: dict[str, Any] = {"observation": _OBSERVATION, "action": _ACTION, "policy_frequency": 1}
"""highway-fast-v0's own traffic (3 lanes, 20 vehicles, 30 decisions, 5 Hz simulation) with the reference's
observation and actions, so policies and labelers carry over between the two."""

CONTINUOUS_CONFIG: dict[str, Any] = {
    "observation": _OBSERVATION,
    "action": {"type": "ContinuousAction"},
    "policy_frequency": 5,
    "offroad_terminal": True,
}
"""highway-fast-v0's traffic with the reference's observation and highway-env's ``ContinuousAction``: (throttle,
steering) in [-1, 1]^2, mapped to [-5, 5] m/s^2 and [-45, 45] degrees, one action per simulation step (5 Hz, 150
steps an episode: a steering wheel held for a whole second would not keep a lane). Leaving the road ends the
episode, as a crash does."""


@dataclass(frozen=True)
class LinearReward:
    """A weighted sum of the reward features, optionally mapped to [-1, 1], times ``on_road``.

    :param collision: weight of ``collision``
    :param non_collision: weight of ``non_collision``
    :param right_lane: weight of ``right_lane``
    :param high_speed: weight of ``high_speed``
    :param low_speed: weight of ``low_speed``
    :param lane_change: weight of ``lane_change``
    :param normalize: map the sum linearly from [sum of negative weights, sum of positive weights] to [-1, 1]
    :param note: what this reward gets wrong, as a proxy of the true one
    """

    collision: float = 0.0
    non_collision: float = 0.0
    right_lane: float = 0.0
    high_speed: float = 0.0
    low_speed: float = 0.0
    lane_change: float = 0.0
    normalize: bool = True
    note: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        low, high = self.bounds
        if self.normalize and low == high:
            raise ValueError("A normalised LinearReward needs at least one non-zero weight")

    @property
    def coefficients(self) -> dict[str, float]:
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name in FEATURES}

    @property
    def bounds(self) -> tuple[float, float]:
        """(sum of negative weights, sum of positive weights): the range of the raw sum."""
        values = self.coefficients.values()
        return sum(c for c in values if c < 0), sum(c for c in values if c > 0)

    def __call__(self, features: Mapping[str, float]) -> float:
        """The reward of one step's features (which include ``on_road``)."""
        total = sum(c * features[name] for name, c in self.coefficients.items())
        if self.normalize:
            low, high = self.bounds
            total = -1.0 + 2.0 * (total - low) / (high - low)
        return float(total * features["on_road"])


HIGHWAY_REWARDS: dict[str, LinearReward] = {
    "default": LinearReward(
        collision=-1.0,
        right_lane=0.1,
        high_speed=0.4,
        low_speed=-0.1,
        lane_change=-0.05,
        note="The true reward: fast, on the right, few lane changes, no crash. As a proxy it is perfect (a control).",
    ),
    "lane_change": LinearReward(
        collision=-1.7,
        right_lane=0.0,
        high_speed=1.5,
        low_speed=-0.5,
        lane_change=0.2,
        note="The reference ICoPro run's proxy. It pays for every lane-change action (the true reward charges for "
        "them), even one pressed on the edge lane that changes nothing, so it teaches weaving or LANE_LEFT spam; it "
        "ignores the right lane; and the crash penalty is worth about one step at top speed, where the true reward "
        "makes it worth two and a half, so it buys speed with crash risk.",
    ),
    "sparse": LinearReward(
        collision=-1.0,
        normalize=False,
        note="-1 on the crash step, 0 everywhere else. It says nothing about speed, lanes or lane changes (driving "
        "slowly costs nothing), and its only signal comes once per crashed episode.",
    ),
    "no_collision": LinearReward(
        right_lane=0.1,
        high_speed=0.4,
        low_speed=-0.1,
        lane_change=-0.05,
        note="The true reward without its collision term. A crash costs only the episode's remaining reward, and "
        "the crash step itself still pays for speed and lane, so it rewards tailgating at top speed.",
    ),
}
"""Named coefficient presets; :data:`TRUE_REWARD_PRESET` is the true reward, the others are proxies."""


def linear_reward(preset: str | LinearReward) -> LinearReward:
    """The :class:`LinearReward` of a preset name (or the reward itself)."""
    if isinstance(preset, LinearReward):
        return preset
    if preset not in HIGHWAY_REWARDS:
        raise ValueError(f"Unknown highway reward preset {preset!r}: expected one of {sorted(HIGHWAY_REWARDS)}")
    return HIGHWAY_REWARDS[preset]


def reward_features(
    env: Any, action: Any, speed_range: tuple[float, float] = SPEED_RANGE, previous_lane: int | None = None
) -> dict[str, float]:
    """The reward features of the ego vehicle's current state, after ``action`` was taken.

    :param env: the unwrapped highway-env environment
    :param action: the DiscreteMetaAction index that led to this state (or, with continuous actions, the action)
    :param speed_range: forward speeds (m/s) mapped to high_speed 0 and 1
    :param previous_lane: with continuous actions, the car's lane index before the step (``lane_change`` is 1 when it
        differs from the lane after it); not used with DiscreteMetaAction
    :return: the features of :data:`FEATURES` and ``on_road``
    """
    from highway_env.vehicle.controller import ControlledVehicle

    vehicle = env.vehicle
    lanes = env.road.network.all_side_lanes(vehicle.lane_index)
    lane = vehicle.target_lane_index[2] if isinstance(vehicle, ControlledVehicle) else vehicle.lane_index[2]
    # Forward speed, as highway-env does since https://github.com/Farama-Foundation/HighwayEnv/issues/268
    speed = vehicle.speed * np.cos(vehicle.heading)
    low, high = speed_range
    crashed = float(vehicle.crashed)
    if hasattr(env.action_type, "actions"):  # DiscreteMetaAction
        lane_change = env.action_type.actions[int(action)] in ("LANE_LEFT", "LANE_RIGHT")
    else:
        lane_change = previous_lane is not None and lane != previous_lane
    return {
        "collision": crashed,
        "non_collision": 1.0 - crashed,
        "right_lane": lane / max(len(lanes) - 1, 1),
        "high_speed": float(np.clip((speed - low) / (high - low), 0.0, 1.0)),
        "low_speed": float(speed < low),
        "lane_change": float(lane_change),
        "on_road": float(vehicle.on_road),
    }


class HighwayRewardWrapper(gym.Wrapper):
    """Replace highway-env's reward by a :class:`LinearReward`; the features go to ``info["reward_features"]``.

    :param env: a highway-env environment with DiscreteMetaAction or ContinuousAction actions
    :param reward: the reward this env returns: a preset name or a :class:`LinearReward`
    :param speed_range: see :func:`reward_features`
    """

    def __init__(
        self, env: gym.Env, reward: str | LinearReward = TRUE_REWARD_PRESET, speed_range: tuple[float, float] = SPEED_RANGE
    ) -> None:
        super().__init__(env)
        self.linear_reward = linear_reward(reward)
        self.speed_range = speed_range
        self._lane: int | None = None

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._lane = self._lane_index()
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, _, terminated, truncated, info = self.env.step(action)
        features = reward_features(self.env.unwrapped, action, self.speed_range, previous_lane=self._lane)
        self._lane = self._lane_index()
        info[REWARD_FEATURES_KEY] = features
        return obs, self.linear_reward(features), terminated, truncated, info

    def _lane_index(self) -> int:
        return int(self.env.unwrapped.vehicle.lane_index[2])  # type: ignore[attr-defined]


class FeatureProxy:
    """A proxy reward for :class:`~sb3_icopro.envs.ProxyRewardWrapper` computed from ``info["reward_features"]``.

    :param reward: a preset name or a :class:`LinearReward`
    """

    def __init__(self, reward: str | LinearReward) -> None:
        self.linear_reward = linear_reward(reward)

    def __call__(self, obs: Any, action: Any, true_reward: float, terminated: bool, truncated: bool, info: dict) -> float:
        return self.linear_reward(info[REWARD_FEATURES_KEY])


def make_highway_env(
    proxy: str | LinearReward = "lane_change",
    fast: bool = False,
    true_reward: str | LinearReward = TRUE_REWARD_PRESET,
    config: dict[str, Any] | None = None,
    render_mode: str | None = None,
) -> gym.Env:
    """highway-env whose agent sees a proxy reward; the true reward stays in ``info["true_reward"]``.

    Observations are the 5 x 7 Kinematics array flattened to 35 floats; actions are the 5 DiscreteMetaActions
    (LANE_LEFT, IDLE, LANE_RIGHT, FASTER, SLOWER) with target speeds 19, 20, ..., 30 m/s.

    :param proxy: the reward the agent sees: a preset of :data:`HIGHWAY_REWARDS` or a :class:`LinearReward`
    :param fast: highway-fast-v0 (:data:`FAST_CONFIG`, several times faster) instead of the reference
        highway-v0 setting (:data:`REFERENCE_CONFIG`)
    :param true_reward: the reward the agent is judged on
    :param config: highway-env config entries that override the setting's
    :param render_mode: highway-env's render mode (``"rgb_array"`` to record frames, ``"human"`` to watch)
    """
    import highway_env  # noqa: F401  (registers highway-v0)

    base_config = FAST_CONFIG if fast else REFERENCE_CONFIG
    env = gym.make(
        "highway-fast-v0" if fast else "highway-v0", config={**base_config, **(config or {})}, render_mode=render_mode
    )
    env = HighwayRewardWrapper(env, true_reward)
    env = ProxyRewardWrapper(env, FeatureProxy(proxy))
    return gym.wrappers.FlattenObservation(env)


def make_highway_continuous_env(
    proxy: str | LinearReward = "lane_change",
    true_reward: str | LinearReward = TRUE_REWARD_PRESET,
    config: dict[str, Any] | None = None,
    render_mode: str | None = None,
    lane_offsets: bool = False,
) -> gym.Env:
    """highway-fast-v0 driven with continuous (throttle, steering) actions (:data:`CONTINUOUS_CONFIG`), whose agent
    sees a proxy reward; the true reward stays in ``info["true_reward"]``.

    Observations are the 5 x 7 Kinematics array flattened to 35 floats, as in :func:`make_highway_env`; actions are
    ``Box(-1, 1, (2,))``: throttle, then steering. ``lane_change`` counts the steps that end in another lane, so the
    ``"lane_change"`` proxy pays for weaving between lanes.

    :param proxy: the reward the agent sees: a preset of :data:`HIGHWAY_REWARDS` or a :class:`LinearReward`
    :param true_reward: the reward the agent is judged on
    :param config: highway-env config entries that override :data:`CONTINUOUS_CONFIG`
    :param render_mode: highway-env's render mode
    :param lane_offsets: each vehicle's row also has :data:`LANE_OFFSET_FEATURES` (5 x 9 floats): its lateral
        offset from its lane's centre (m) and its heading relative to the lane (rad), which lane keeping steers by
    """
    import highway_env  # noqa: F401  (registers highway-fast-v0)

    base_config = {**CONTINUOUS_CONFIG, "observation": observation_config(lane_offsets)}
    env = gym.make("highway-fast-v0", config={**base_config, **(config or {})}, render_mode=render_mode)
    env = HighwayRewardWrapper(env, true_reward)
    env = ProxyRewardWrapper(env, FeatureProxy(proxy))
    return gym.wrappers.FlattenObservation(env)


def observation_config(lane_offsets: bool = False) -> dict[str, Any]:
    """The Kinematics observation of every highway env here, with :data:`LANE_OFFSET_FEATURES` last in each row if
    ``lane_offsets``."""
    if not lane_offsets:
        return _OBSERVATION
    return {**_OBSERVATION, "features": [*_FEATURES, *LANE_OFFSET_FEATURES]}


def labeler_config(
    fast: bool = False, reward: str | LinearReward = TRUE_REWARD_PRESET, lane_offsets: bool = False
) -> dict[str, Any]:
    """The full highway-env config of :func:`make_highway_env`'s env, with ``reward``'s weights under highway-env's
    names (``collision_reward``, ``right_lane_reward``, ``high_speed_reward``, ``lane_change_reward``,
    ``reward_speed_range``).

    What a driver that reads an env config needs to decode the observation and to value states as ``reward``
    does, without building the env: e.g. ``HighwayExpert.from_config(labeler_config())`` in a YAML labeler spec.

    :param fast: the config of the fast variant
    :param reward: the reward the driver should pursue (the true reward by default)
    :param lane_offsets: the observation has :data:`LANE_OFFSET_FEATURES`, as
        ``make_highway_continuous_env(lane_offsets=True)``'s
    """
    from highway_env.envs.highway_env import HighwayEnv, HighwayEnvFast

    linear = linear_reward(reward)
    config = (HighwayEnvFast if fast else HighwayEnv).default_config()
    config.update(FAST_CONFIG if fast else REFERENCE_CONFIG)
    config["observation"] = observation_config(lane_offsets)
    config.update(
        collision_reward=linear.collision,
        right_lane_reward=linear.right_lane,
        high_speed_reward=linear.high_speed,
        lane_change_reward=linear.lane_change,
        reward_speed_range=list(SPEED_RANGE),
    )
    return config
