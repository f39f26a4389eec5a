"""A Pendulum-v1 controller: pump energy until the pendulum reaches the top, then balance it with a PD law."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from sb3_icopro.experts.base import ScriptedExpert

MAX_TORQUE = 2.0  # Pendulum-v1's max_torque
GRAVITY, MASS, LENGTH = 10.0, 1.0, 1.0  # Pendulum-v1's g (default), m, l


@dataclass
class PendulumExpert(ScriptedExpert):
    """Energy-shaping swing-up and PD balance for Pendulum-v1, from the observation ``(cos theta, sin theta,
    theta_dot)`` alone (theta = 0 upright).

    Far from the top it drives the pendulum's energy ``E = m l^2 theta_dot^2 / 6 + m g l cos(theta) / 2`` towards
    that of resting upright (``m g l / 2``): since ``dE/dt = theta_dot * torque``, the torque
    ``energy_gain * (E_top - E) * theta_dot`` pumps energy in (or out) at every swing. Within ``capture_angle`` of the
    top it balances: ``torque = -(kp * theta + kd * theta_dot)``. Torques are clipped to [-2, 2].

    :param energy_gain: gain of the swing-up law (N m per J per rad/s)
    :param kp: proportional gain of the balance law (N m per rad)
    :param kd: derivative gain of the balance law (N m per rad/s)
    :param capture_angle: ``|theta|`` (rad) under which it balances instead of swinging
    :param tolerance: torque difference (N m) under which an agent's action counts as the expert's own, when it
        labels (:class:`~sb3_icopro.labelers.OracleLabeler` corrects only larger disagreements)
    """

    energy_gain: float = 1.0
    kp: float = 10.0
    kd: float = 2.0
    capture_angle: float = 0.35
    tolerance: float = 0.25

    action_dtype = np.float32

    def act(self, observation: np.ndarray, info: Mapping[str, Any]) -> np.ndarray:
        cos_theta, sin_theta, theta_dot = (float(value) for value in observation[:3])
        theta = float(np.arctan2(sin_theta, cos_theta))
        if abs(theta) < self.capture_angle:
            torque = -(self.kp * theta + self.kd * theta_dot)
        else:
            energy = MASS * LENGTH**2 * theta_dot**2 / 6.0 + MASS * GRAVITY * LENGTH * cos_theta / 2.0
            top = MASS * GRAVITY * LENGTH / 2.0
            # A pendulum at rest at the bottom has no speed to pump with: push it off.
            push = theta_dot if abs(theta_dot) > 1e-3 else 1.0
            torque = self.energy_gain * (top - energy) * push
        return np.array([np.clip(torque, -MAX_TORQUE, MAX_TORQUE)], dtype=np.float32)

    @property
    def action_tolerance(self) -> np.ndarray:
        """(1,) the torque difference under which an agent's action is as good as the expert's."""
        return np.array([self.tolerance])
