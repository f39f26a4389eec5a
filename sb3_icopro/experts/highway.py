"""A rule-based highway-env driver that acts from the Kinematics observation alone.

It reads the observation the agent sees (un-normalised with the environment's own feature ranges), puts every
observed vehicle in a lane from its lateral position, and then, each decision:

1. brakes when the car ahead is too close or closing too fast, unless a neighbouring lane offers a safe escape;
2. changes lane when the car ahead is near, closing, or slow, and a neighbouring lane has room ahead and behind;
3. otherwise moves to the right when that lane is free (highway-env rewards the right lane), or goes faster.

Actions are highway-env's ``DiscreteMetaAction`` indices: LANE_LEFT 0, IDLE 1, LANE_RIGHT 2, FASTER 3, SLOWER 4.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sb3_icopro.experts.base import ScriptedExpert

LANE_LEFT, IDLE, LANE_RIGHT, FASTER, SLOWER = range(5)
LANE_WIDTH = 4.0  # highway-env's AbstractLane.DEFAULT_WIDTH, m
VEHICLE_LENGTH = 5.0  # highway-env's Vehicle.LENGTH, m
MAX_SPEED = 40.0  # highway-env's Vehicle.MAX_SPEED, m/s, which sets the default feature ranges
DEFAULT_FEATURES = ("presence", "x", "y", "vx", "vy")
DEFAULT_TARGET_SPEEDS = (20.0, 25.0, 30.0)  # highway-env's MDPVehicle.DEFAULT_TARGET_SPEEDS
N_ACTIONS = 5
# Among equally good actions, prefer keeping the lane and speed.
PREFERENCE = (IDLE, FASTER, LANE_RIGHT, LANE_LEFT, SLOWER)
TIE_TOLERANCE = 1e-9  # values this close count as equal


def best_action(values: np.ndarray) -> int:
    """The action of best value, ties (within :data:`TIE_TOLERANCE`) broken by :data:`PREFERENCE`.

    :param values: (5,) a value per action
    """
    best = set(np.flatnonzero(values >= values.max() - TIE_TOLERANCE).tolist())
    return next(action for action in PREFERENCE if action in best)


def current_lane(y: float, vy: float, lanes_count: int) -> int:
    """The lane a car at lateral position ``y`` (m) is in, or heading to when it is changing lanes (``vy``, m/s)."""
    lane = int(np.clip(round(y / LANE_WIDTH), 0, lanes_count - 1))
    if abs(y - LANE_WIDTH * lane) > 0.3 and abs(vy) > 0.3:
        lane = int(np.clip(round(y / LANE_WIDTH + 0.5 * np.sign(vy)), 0, lanes_count - 1))
    return lane


@dataclass(frozen=True)
class KinematicsLayout:
    """How a highway-env Kinematics observation is laid out, read from the environment's config.

    :param features: the feature names, in order (must include ``x``, ``y`` and ``vx``)
    :param vehicles_count: rows of the observation (the ego vehicle first)
    :param lanes_count: lanes of the road
    :param absolute: other vehicles' features are absolute, not relative to the ego vehicle
    :param normalize: features are mapped from ``features_range`` to [-1, 1]
    :param features_range: feature -> [min, max]; highway-env's defaults (which depend on the lane count) when
        ``None``
    """

    features: tuple[str, ...] = DEFAULT_FEATURES
    vehicles_count: int = 5
    lanes_count: int = 3
    absolute: bool = False
    normalize: bool = True
    features_range: Mapping[str, Sequence[float]] | None = None

    def __post_init__(self) -> None:
        missing = [name for name in ("x", "y", "vx") if name not in self.features]
        if missing:
            raise ValueError(f"The highway driver needs the Kinematics features x, y and vx; missing {missing}")

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> KinematicsLayout:
        """The layout of a highway-env config (``env.unwrapped.config``), for a ``Kinematics`` observation."""
        observation = config.get("observation", {})
        if observation.get("type", "Kinematics") != "Kinematics":
            raise ValueError(f"The highway driver reads a Kinematics observation, not {observation.get('type')!r}")
        return cls(
            features=tuple(observation.get("features") or DEFAULT_FEATURES),
            vehicles_count=int(observation.get("vehicles_count", 5)),
            lanes_count=int(config.get("lanes_count", 4)),
            absolute=bool(observation.get("absolute", False)),
            normalize=bool(observation.get("normalize", True)),
            features_range=observation.get("features_range"),
        )

    @property
    def ranges(self) -> dict[str, tuple[float, float]]:
        if self.features_range:
            return {name: (float(low), float(high)) for name, (low, high) in self.features_range.items()}
        side = LANE_WIDTH * self.lanes_count
        return {
            "x": (-5.0 * MAX_SPEED, 5.0 * MAX_SPEED),
            "y": (-side, side),
            "vx": (-2.0 * MAX_SPEED, 2.0 * MAX_SPEED),
            "vy": (-2.0 * MAX_SPEED, 2.0 * MAX_SPEED),
        }

    @property
    def size(self) -> int:
        """The number of values of one observation: vehicles x features."""
        return self.vehicles_count * len(self.features)

    def check_size(self, size: int, single: bool = True) -> None:
        """Fail with a message that says how to build the driver when observations do not have this layout."""
        if (size != self.size) if single else (size % self.size != 0):
            raise ValueError(
                f"This highway driver reads observations of {self.vehicles_count} vehicles x {len(self.features)} "
                f"features ({self.size} values), got {size}: build it from the env it drives, "
                "HighwayExpert.from_env(env) or HighwayExpert.from_config(env.unwrapped.config)"
            )

    def decode(self, observation: np.ndarray) -> dict[str, np.ndarray]:
        """Feature name -> (vehicles_count,) values in metres and m/s; other vehicles relative to the ego one."""
        self.check_size(np.size(observation))
        rows = np.asarray(observation, dtype=np.float64).reshape(self.vehicles_count, len(self.features))
        values = {name: rows[:, index].copy() for index, name in enumerate(self.features)}
        if self.normalize:
            for name, (low, high) in self.ranges.items():
                if name in values:
                    values[name] = low + (values[name] + 1.0) * (high - low) / 2.0
        if "presence" not in values:
            values["presence"] = (np.abs(rows).sum(axis=1) > 0).astype(np.float64)
        if self.absolute:
            for name in ("x", "y", "vx", "vy"):
                if name in values:
                    values[name][1:] -= values[name][0]
        return values


@dataclass
class HighwayExpert(ScriptedExpert):
    """A hand-written driver for highway-env's highway environments that acts from the observation alone.

    Each decision it looks a few seconds ahead: for every pair of next two actions (then a cautious keep-lane
    continuation) it predicts its own motion with highway-env's speed and lane controllers and the observed cars'
    motion at constant speed, and takes the first action of the pair with the best predicted reward, where a
    predicted contact (with a safety margin) costs a crash. :meth:`action_values` gives each first action's value
    (that of its best pair), so that :class:`~sb3_icopro.labelers.OracleLabeler` corrects where the agent's action
    costs the most.

    Build it from the environment it drives or labels, so that it decodes the observation as the env encodes it
    and values speed and lanes as the env rewards them: ``HighwayExpert.from_env(env)``.

    :param layout: the observation's layout
    :param target_speeds: the speeds FASTER and SLOWER step through (the action config's ``target_speeds``)
    :param policy_frequency: decisions per second (the env's ``policy_frequency``)
    :param reward_speed_range: speeds mapped to [0, 1] for the speed reward (the env's ``reward_speed_range``)
    :param high_speed_reward: weight of speed in the reward (the env's ``high_speed_reward``)
    :param right_lane_reward: weight of the right lane (the env's ``right_lane_reward``)
    :param lane_change_reward: reward of a lane change action (the env's ``lane_change_reward``)
    :param collision_reward: reward of a crash (the env's ``collision_reward``)
    :param horizon: seconds looked ahead
    :param crash_penalty: extra cost of a predicted crash, in steps of reward lost
    :param longitudinal_margin: extra distance (m) kept to other cars, growing by ``margin_growth`` m per second
        of prediction
    :param margin_growth: growth of the longitudinal margin with the prediction's time (m/s)
    :param lateral_margin: extra lateral distance (m) kept to other cars
    :param top_speed: never aim above this speed (m/s); ``None`` for the fastest target speed
    :param unseen_speed: when the observation is full (as many cars seen as it has rows), assume a car of this
        speed (m/s) just beyond the farthest one seen, in every lane; ``None`` assumes nothing is hidden
    :param anticipate_lane_change: plan from the lane the car is heading to when it is off its lane's centre and
        moving sideways (:func:`current_lane`); ``False``: from the nearest lane, whatever its lateral speed
    """

    layout: KinematicsLayout = field(default_factory=KinematicsLayout)
    target_speeds: Sequence[float] = DEFAULT_TARGET_SPEEDS
    policy_frequency: float = 1.0
    reward_speed_range: Sequence[float] = (20.0, 30.0)
    high_speed_reward: float = 0.4
    right_lane_reward: float = 0.1
    lane_change_reward: float = 0.0
    collision_reward: float = -1.0
    horizon: float = 6.0
    crash_penalty: float = 10.0
    longitudinal_margin: float = 1.0
    margin_growth: float = 0.5
    lateral_margin: float = 0.4
    top_speed: float | None = None
    unseen_speed: float | None = None
    anticipate_lane_change: bool = True

    # highway-env's controllers, measured: speed tracks its target with a 0.6 s time constant; a lane change
    # closes the lateral gap by these factors over successive 0.2 s, then by about 0.55 per 0.2 s.
    _DT = 0.2
    _SPEED_TAU = 0.6
    _LANE_CHANGE_DECAY = (0.83, 0.63, 0.57)
    _LATERAL_DECAY = 0.55

    def lane_of(self, y: float, vy: float) -> int:
        """The lane the car at lateral position ``y`` (m) with lateral speed ``vy`` (m/s) is planned from: the one it
        is heading to (:func:`current_lane`), or the nearest one if not ``anticipate_lane_change``."""
        return current_lane(y, vy if self.anticipate_lane_change else 0.0, self.layout.lanes_count)

    @classmethod
    def from_config(cls, config: Mapping[str, Any], **kwargs: Any) -> HighwayExpert:
        """A driver for the env configured by ``config`` (``env.unwrapped.config``); ``kwargs`` override."""
        action = config.get("action", {})
        if action.get("type", "DiscreteMetaAction") != "DiscreteMetaAction":
            raise ValueError(f"The highway driver uses DiscreteMetaAction, not {action.get('type')!r}")
        speeds = action.get("target_speeds")
        settings: dict[str, Any] = {
            "layout": KinematicsLayout.from_config(config),
            "target_speeds": tuple(float(s) for s in speeds) if speeds is not None else DEFAULT_TARGET_SPEEDS,
        }
        for name in (
            "policy_frequency",
            "reward_speed_range",
            "high_speed_reward",
            "right_lane_reward",
            "lane_change_reward",
            "collision_reward",
        ):
            if name in config:
                settings[name] = config[name]
        settings.update(kwargs)
        return cls(**settings)

    @classmethod
    def from_env(cls, env: Any, **kwargs: Any) -> HighwayExpert:
        """A driver for ``env`` (a highway-env environment, wrapped or not)."""
        return cls.from_config(env.unwrapped.config, **kwargs)

    def split_rows(self, observation: np.ndarray) -> tuple[np.ndarray, bool]:
        """A single observation is ``(vehicles, features)`` or flat; a batch is any stack of them."""
        single = self.layout.size
        self.layout.check_size(observation.size, single=False)
        return observation.reshape(-1, single), observation.size == single

    def __post_init__(self) -> None:
        self._speeds = np.asarray(sorted(self.target_speeds), dtype=np.float64)
        if self.top_speed is not None:
            allowed = self._speeds[self._speeds <= self.top_speed + 1e-9]
            self._speeds_cap = float(allowed.max()) if len(allowed) else float(self._speeds.min())
        else:
            self._speeds_cap = float(self._speeds.max())
        # Every pair of first two actions; afterwards a cautious continuation.
        self._plans = np.array([(a, b) for a in range(5) for b in range(5)], dtype=np.int64)

    # ------------------------------------------------------------------------------------------------ dynamics
    def _speed_index(self, speed: np.ndarray) -> np.ndarray:
        speeds = self._speeds
        if len(speeds) == 1:
            return np.zeros_like(speed, dtype=np.int64)
        x = (speed - speeds[0]) / (speeds[-1] - speeds[0])
        return np.clip(np.round(x * (len(speeds) - 1)), 0, len(speeds) - 1).astype(np.int64)

    def _reward(self, speed: np.ndarray, lane: np.ndarray) -> np.ndarray:
        low, high = self.reward_speed_range
        speed_term = np.clip((speed - low) / (high - low), 0.0, 1.0)
        lanes = max(self.layout.lanes_count - 1, 1)
        raw = self.high_speed_reward * speed_term + self.right_lane_reward * lane / lanes
        best = self.high_speed_reward + self.right_lane_reward + max(self.lane_change_reward, 0.0)
        worst = self.collision_reward + min(self.lane_change_reward, 0.0)
        return (raw - worst) / (best - worst)

    def act(self, observation: np.ndarray, info: Mapping[str, Any]) -> int:
        return self.act_with_values(observation, info)[0]

    def action_values(self, observation: np.ndarray, info: Mapping[str, Any]) -> np.ndarray:
        """(5,) the predicted value of each first action: that of the best plan starting with it.

        Values are discounted sums of the predicted reward (scaled to [0, 1] per second, as the env scales it), less
        ``crash_penalty`` for a predicted crash; :meth:`act` takes the best one, ties broken by :data:`PREFERENCE`.
        """
        plan_values = self._plan_values(observation)
        first = self._plans[:, 0]
        return np.array([plan_values[first == action].max() for action in range(N_ACTIONS)])

    def act_with_values(self, observation: np.ndarray, info: Mapping[str, Any]) -> tuple[int, np.ndarray]:
        values = self.action_values(observation, info)
        return best_action(values), values

    def _plan_values(self, observation: np.ndarray) -> np.ndarray:
        """(n_plans,) the predicted value of each plan of :attr:`_plans`."""
        values = self.layout.decode(observation)
        lanes = self.layout.lanes_count
        ego_y, ego_speed = float(values["y"][0]), float(values["vx"][0])
        ego_vy = float(values["vy"][0]) if "vy" in values else 0.0
        present = np.flatnonzero(values["presence"][1:] > 0.5) + 1
        other_x = values["x"][present]
        other_y = ego_y + values["y"][present]
        other_speed = ego_speed + values["vx"][present]
        other_vy = ego_vy + values["vy"][present] if "vy" in values else np.zeros(len(present))
        if len(present) == self.layout.vehicles_count - 1 and self.unseen_speed is not None:
            # Every slot is used, so cars beyond the farthest one seen may be hidden: assume one, at the edge of
            # what is seen, in every lane.
            reach = float(np.abs(other_x).max()) + 1.0
            other_x = np.concatenate([other_x, np.full(lanes, reach)])
            other_y = np.concatenate([other_y, LANE_WIDTH * np.arange(lanes)])
            other_speed = np.concatenate([other_speed, np.full(lanes, self.unseen_speed)])
            other_vy = np.concatenate([other_vy, np.zeros(lanes)])
        # Where each car is heading laterally: the lane centre it drifts to.
        drift = np.where(np.abs(other_vy) > 0.3, np.sign(other_vy) * LANE_WIDTH / 2, 0.0)
        other_target_y = LANE_WIDTH * np.clip(np.round((other_y + drift) / LANE_WIDTH), 0, lanes - 1)

        lane_now = self.lane_of(ego_y, ego_vy)

        n_plans = len(self._plans)
        steps_per_decision = max(1, round(1.0 / (self.policy_frequency * self._DT)))
        n_decisions = max(2, int(np.ceil(self.horizon * self.policy_frequency)))
        x = np.zeros(n_plans)
        y = np.full(n_plans, ego_y)
        speed = np.full(n_plans, ego_speed)
        target_speed = np.full(n_plans, ego_speed)
        target_lane = np.full(n_plans, lane_now)
        since_change = np.full(n_plans, 99)
        value = np.zeros(n_plans)
        alive = np.ones(n_plans, dtype=bool)
        discount = 1.0
        t = 0.0
        for decision in range(n_decisions):
            if decision < self._plans.shape[1]:
                action = self._plans[:, decision]
            else:
                action = self._continuation(x, y, speed, t, other_x, other_y, other_speed)
            index = self._speed_index(speed)
            target_speed = np.where(action == FASTER, self._speeds[np.clip(index + 1, 0, len(self._speeds) - 1)], target_speed)
            target_speed = np.where(action == SLOWER, self._speeds[np.clip(index - 1, 0, len(self._speeds) - 1)], target_speed)
            target_speed = np.minimum(target_speed, max(self._speeds_cap, float(self._speeds.min())))
            new_lane = np.clip(target_lane + (action == LANE_RIGHT) - (action == LANE_LEFT), 0, lanes - 1)
            since_change = np.where(new_lane != target_lane, 0, since_change)
            target_lane = new_lane
            if decision == 0:
                value += self.lane_change_reward * ((action == LANE_LEFT) | (action == LANE_RIGHT))
            for _ in range(steps_per_decision):
                t += self._DT
                speed = speed + (target_speed - speed) * self._DT / self._SPEED_TAU
                x = x + speed * self._DT
                decay = np.array([*self._LANE_CHANGE_DECAY, self._LATERAL_DECAY])[np.minimum(since_change, 3)]
                since_change = since_change + 1
                y = LANE_WIDTH * target_lane + (y - LANE_WIDTH * target_lane) * decay
                crashed = self._contact(x, y, t, other_x, other_y, other_speed, other_vy, other_target_y)
                value += np.where(alive & ~crashed, discount * self._reward(speed, target_lane) * self._DT, 0.0)
                value -= np.where(alive & crashed, discount * self.crash_penalty, 0.0)
                alive &= ~crashed
            discount *= 0.9
        return value

    def _others_at(
        self, t: float, other_x: np.ndarray, other_y: np.ndarray, other_speed: np.ndarray, other_target_y: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        decay = self._LATERAL_DECAY ** (t / self._DT)
        return other_x + other_speed * t, other_target_y + (other_y - other_target_y) * decay

    def _contact(
        self,
        x: np.ndarray,
        y: np.ndarray,
        t: float,
        other_x: np.ndarray,
        other_y: np.ndarray,
        other_speed: np.ndarray,
        other_vy: np.ndarray,
        other_target_y: np.ndarray,
    ) -> np.ndarray:
        if len(other_x) == 0:
            return np.zeros(len(x), dtype=bool)
        ox, oy = self._others_at(t, other_x, other_y, other_speed, other_target_y)
        near_x = np.abs(x[:, None] - ox[None]) < VEHICLE_LENGTH + self.longitudinal_margin + self.margin_growth * t
        near_y = np.abs(y[:, None] - oy[None]) < 2.0 + self.lateral_margin
        return (near_x & near_y).any(axis=1)

    def _continuation(
        self,
        x: np.ndarray,
        y: np.ndarray,
        speed: np.ndarray,
        t: float,
        other_x: np.ndarray,
        other_y: np.ndarray,
        other_speed: np.ndarray,
    ) -> np.ndarray:
        """Keep the lane; slow down when the car ahead is less than 1.5 s away."""
        if len(other_x) == 0:
            return np.full(len(x), IDLE)
        ox = other_x + other_speed * t
        gap = ox[None] - x[:, None] - VEHICLE_LENGTH
        same_lane = np.abs(y[:, None] - other_y[None]) < 2.0 + self.lateral_margin
        ahead = same_lane & (gap > -1.0)
        headway = np.where(ahead, gap / np.maximum(speed[:, None], 1.0), np.inf).min(axis=1)
        return np.where(headway < 1.5, SLOWER, IDLE)
