"""A highway-env driver for continuous (throttle, steering) actions: :class:`HighwayExpert` chooses the lane and the
speed, and two feedback laws (highway-env's own lane and speed controllers, read from the observation) follow them."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sb3_icopro.experts.base import ScriptedExpert
from sb3_icopro.experts.highway import (
    FASTER,
    LANE_LEFT,
    LANE_RIGHT,
    LANE_WIDTH,
    SLOWER,
    VEHICLE_LENGTH,
    HighwayExpert,
)

# highway-env's ContinuousAction ranges and ControlledVehicle gains (highway_env.vehicle.controller).
ACCELERATION_RANGE = (-5.0, 5.0)  # m/s^2
STEERING_RANGE = (-np.pi / 4, np.pi / 4)  # rad
KP_A = 1 / 0.6  # 1/s, speed
KP_HEADING = 1 / 0.2  # 1/s
KP_LATERAL = 1 / 0.6  # 1/s
TARGET_SPEEDS = tuple(float(speed) for speed in np.linspace(19, 30, 12))  # as make_highway_env's meta-actions


@dataclass
class HighwayContinuousExpert(ScriptedExpert):
    """Drives highway-env's ``ContinuousAction`` (throttle, steering in [-1, 1]) from the Kinematics observation.

    At every step the discrete :class:`HighwayExpert` (``planner``) decides, as if it drove with meta-actions, whether
    to change lane and whether to speed up or slow down; the target lane is the car's lane (``planner.lane_of``)
    shifted by that decision and the target speed the next of ``planner.target_speeds`` up or down from the nearest
    one (the nearest one on IDLE). Throttle tracks the speed (``KP_A``), steering the target lane's centre through a
    heading reference, as highway-env's ``ControlledVehicle`` does. The observation must include the ``cos_h`` and
    ``sin_h`` features (:func:`~sb3_icopro.envs.highway.make_highway_continuous_env`'s does).

    :param planner: the meta-action driver that chooses lane and speed; its ``policy_frequency`` is that of its
        plan (one decision a second works), whatever the env's
    :param acceleration_range: the env's ``ContinuousAction`` acceleration range (m/s^2), which throttle 1 reaches
    :param steering_range: its steering range (rad)
    :param tolerance: (throttle, steering) differences under which an agent's action counts as the expert's own,
        when it labels: 0.3 is 1.5 m/s^2 of acceleration, 0.1 is 4.5 degrees of steering
    :param lateral_gain: 1/s, how fast the lateral offset to the target lane's centre is closed (highway-env's
        ``KP_LATERAL``)
    :param heading_gain: 1/s, how fast the heading follows its reference (highway-env's ``KP_HEADING``)
    """

    planner: HighwayExpert
    acceleration_range: Sequence[float] = ACCELERATION_RANGE
    steering_range: Sequence[float] = STEERING_RANGE
    tolerance: Sequence[float] = (0.3, 0.1)
    lateral_gain: float = KP_LATERAL
    heading_gain: float = KP_HEADING

    action_dtype = np.float32

    @classmethod
    def from_config(
        cls, config: Mapping[str, Any], anticipate_lane_change: bool = True, **kwargs: Any
    ) -> HighwayContinuousExpert:
        """A driver for the env configured by ``config`` (``env.unwrapped.config``, or
        :func:`~sb3_icopro.envs.highway.labeler_config` for the reward to pursue); ``kwargs`` override.

        The planner reads the same config with meta-actions (target speeds 19, 20, ..., 30 m/s) at one decision a
        second; the ranges are those of the config's ``ContinuousAction``.

        :param anticipate_lane_change: the planner's (:class:`HighwayExpert`): off its lane's centre and moving
            sideways, the car is in the lane it heads to, so a drift of 0.3 m at 0.3 m/s becomes a lane change;
            ``False``: the car is in its nearest lane
        """
        action = dict(config.get("action", {}))
        settings: dict[str, Any] = {}
        if action.get("type") == "ContinuousAction":
            settings["acceleration_range"] = tuple(action.get("acceleration_range") or ACCELERATION_RANGE)
            settings["steering_range"] = tuple(action.get("steering_range") or STEERING_RANGE)
            action = {"type": "DiscreteMetaAction", "target_speeds": list(TARGET_SPEEDS)}
        planner_config = {**config, "action": action, "policy_frequency": 1}
        settings["planner"] = HighwayExpert.from_config(planner_config, anticipate_lane_change=anticipate_lane_change)
        settings.update(kwargs)
        return cls(**settings)

    @classmethod
    def from_env(cls, env: Any, **kwargs: Any) -> HighwayContinuousExpert:
        """A driver for ``env`` (a highway-env environment with ``ContinuousAction``, wrapped or not)."""
        return cls.from_config(env.unwrapped.config, **kwargs)

    def split_rows(self, observation: np.ndarray) -> tuple[np.ndarray, bool]:
        return self.planner.split_rows(observation)

    @property
    def action_tolerance(self) -> np.ndarray:
        """(2,) the throttle and steering differences under which an agent's action is as good as the expert's."""
        return np.asarray(self.tolerance, dtype=np.float64)

    def act(self, observation: np.ndarray, info: Mapping[str, Any]) -> np.ndarray:
        target_lane, target_speed = self.targets(observation, info)
        return self.control(observation, target_lane, target_speed)

    def targets(self, observation: np.ndarray, info: Mapping[str, Any]) -> tuple[int, float]:
        """(target lane index, target speed in m/s): the planner's meta-action, applied to the car's lane and speed."""
        meta = self.planner.act(observation, info)
        car = self._ego(observation)
        lane = self.planner.lane_of(car["y"], car["vy"])
        target_lane = int(np.clip(lane + (meta == LANE_RIGHT) - (meta == LANE_LEFT), 0, self.planner.layout.lanes_count - 1))
        speeds = np.asarray(sorted(self.planner.target_speeds))
        index = int(np.argmin(np.abs(speeds - car["speed"]))) + (meta == FASTER) - (meta == SLOWER)
        return target_lane, float(speeds[int(np.clip(index, 0, len(speeds) - 1))])

    def steering_inputs(self, observation: np.ndarray, info: Mapping[str, Any]) -> tuple[float, float]:
        """What the steering responds to: the car's lateral offset from its target lane's centre (m) and its heading
        (rad); near the centre line the steering is about linear in the two (benchmarks/studies/bc_ceiling.py fits it)."""
        target_lane, _ = self.targets(observation, info)
        car = self._ego(observation)
        return car["y"] - LANE_WIDTH * target_lane, car["heading"]

    def control(self, observation: np.ndarray, target_lane: int, target_speed: float) -> np.ndarray:
        """(throttle, steering) in [-1, 1] that take the car towards ``target_speed`` (m/s) and the centre of lane
        ``target_lane``, as highway-env's ``ControlledVehicle`` would steer and accelerate."""
        car = self._ego(observation)
        speed = car["speed"]
        acceleration = KP_A * (target_speed - speed)
        lateral_speed = -self.lateral_gain * (car["y"] - LANE_WIDTH * target_lane)
        heading_reference = np.clip(np.arcsin(np.clip(lateral_speed / speed, -1, 1)), -np.pi / 4, np.pi / 4)
        heading_rate = self.heading_gain * _wrap_to_pi(heading_reference - car["heading"])
        slip = np.arcsin(np.clip(VEHICLE_LENGTH / 2 / speed * heading_rate, -1, 1))
        steering = float(np.arctan(2 * np.tan(slip)))
        return np.array(
            [_normalise(acceleration, self.acceleration_range), _normalise(steering, self.steering_range)], dtype=np.float32
        )

    def _ego(self, observation: np.ndarray) -> dict[str, float]:
        """The ego car's lateral position y (m), lateral speed vy (m/s), heading (rad) and speed (m/s)."""
        values = self.planner.layout.decode(observation)
        vx = float(values["vx"][0])
        vy = float(values["vy"][0]) if "vy" in values else 0.0
        heading = float(np.arctan2(values["sin_h"][0], values["cos_h"][0])) if "sin_h" in values else 0.0
        return {"y": float(values["y"][0]), "vy": vy, "heading": heading, "speed": max(float(np.hypot(vx, vy)), 1e-3)}


def _normalise(value: float, bounds: Sequence[float]) -> float:
    """``value`` mapped from ``bounds`` to [-1, 1], clipped (ContinuousAction's inverse map)."""
    low, high = bounds
    return float(np.clip(2.0 * (value - low) / (high - low) - 1.0, -1.0, 1.0))


def _wrap_to_pi(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)
