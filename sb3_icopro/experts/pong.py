"""A Pong player from the emulator RAM: it predicts where the ball will cross its paddle's line and moves the
paddle so that it stops there.

RAM addresses (minimal action set of ``PongNoFrameskip-v4``): player paddle ``ram[51]``, ball x ``ram[49]``,
ball y ``ram[54]``; the ball is out of play while ``ram[49] == 0`` or ``ram[54] == 0``. RIGHT (2) moves the
paddle up (``ram[51]`` decreases), LEFT (3) moves it down. The paddle has inertia: released, it coasts on by
about 0.7 of its last per-step displacement, so the expert aims where the paddle will stop, not where it is.
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from sb3_icopro.experts.ram import RamExpert, Role

NOOP, FIRE, UP, DOWN, UP_FIRE, DOWN_FIRE = range(6)  # RIGHT moves the paddle up, LEFT down
PADDLE, BALL_X, BALL_Y = 51, 49, 54


@dataclass
class PongGeometry:
    """Where things are, in RAM units (measured with the default AtariWrapper, 4 frames an agent step).

    :param hit_x: ball x at which the player's paddle returns it
    :param last_x: ball x past which the paddle can no longer return it
    :param top: smallest ball y (the ball bounces there)
    :param bottom: largest ball y
    :param aim_offset: paddle value minus ball y to aim at (-6 is the paddle's centre, which returns the ball
        flat; near the ends of the hit window the return is steeper and harder for the opponent)
    :param hit_window: paddle value minus ball y at the paddle's line for which the ball is returned (the paddle
        covers screen rows ``ram[51] - 14 .. ram[51] + 1``, the ball ``ram[54] - 14 .. ram[54] - 11``)
    :param rest: paddle value to wait at while the ball goes away
    """

    hit_x: float = 188.0
    last_x: float = 194.0
    top: float = 45.0
    bottom: float = 206.0
    aim_offset: float = -6.0
    hit_window: tuple[float, float] = (-15.0, 3.0)
    steep_aims: tuple[float, float] | None = (-2.0, -12.0)
    send_low_balls_up: bool = True
    rest: float = 120.0


def paddle_push(action: int) -> int:
    """-1 for the actions that move the paddle up, +1 down, 0 otherwise (-1, unknown, counts as 0)."""
    return {UP: -1, DOWN: 1, UP_FIRE: -1, DOWN_FIRE: 1}.get(int(action), 0)


class PongExpert(RamExpert):
    """Plays the right paddle of Atari Pong from the RAM (see the module's doc).

    Each step it predicts where the ball will cross the paddle's line and when, then tries every plan "press UP
    (or DOWN) for k steps, then let go" on a model of the paddle, and takes the first action of the plan that
    brings the paddle closest to the crossing point by the time the ball arrives. The paddle model, fitted on
    60k agent steps of random play: ``p[t+1] = 1.233 p[t] - 0.235 p[t-1] + 7.92 u[t] + 9.51 u[t-1] + 0.26``,
    with ``u`` = -1 (up), 0, +1 (down): the paddle answers an action over two steps.

    :param role: ``"labeler"`` (default: judge the actions of ICoPro queries) or ``"policy"`` (play); see
        :class:`~sb3_icopro.experts.ram.RamExpert`
    :param geometry: the RAM positions of the paddle line, walls and aim
    :param tolerance: when letting go ends this close to the target (RAM units), let go
    :param late_steps: this close to the ball's arrival (agent steps), let go as long as the ball is returned
    :param margin: ... with this margin inside the hit window (RAM units)
    """

    PADDLE_MODEL: ClassVar[tuple[float, float, float, float, float]] = (1.233, -0.235, 7.916, 9.51, 0.256)
    PADDLE_RANGE: ClassVar[tuple[float, float]] = (38.0, 203.0)
    history_needed = 3

    def __init__(
        self,
        role: Role = "labeler",
        geometry: PongGeometry | None = None,
        tolerance: float = 4.0,
        late_steps: float = 2.0,
        margin: float = 2.0,
    ) -> None:
        super().__init__(role)
        self.geometry = geometry if geometry is not None else PongGeometry()
        self.tolerance = tolerance
        self.late_steps = late_steps
        self.margin = margin

    def predicted_crossing(self, x: float, y: float, vx: float, vy: float) -> tuple[float, float]:
        """(ball y where it will reach the paddle's line, bouncing off the walls; agent steps until then)."""
        g = self.geometry
        steps = max((g.hit_x - x) / vx, 0.0)
        y = y + vy * steps
        span = g.bottom - g.top
        y = (y - g.top) % (2 * span)  # unfold the bounces
        return float(g.top + (2 * span - y if y > span else y)), steps

    def target(self, rams: np.ndarray) -> tuple[float, float, float]:
        """(paddle value to aim at, agent steps left to get there, its offset from the ball's y there); ``rams``
        rows: now, one step ago, ..."""
        g = self.geometry
        x, y = float(rams[0, BALL_X]), float(rams[0, BALL_Y])
        px, py = float(rams[1, BALL_X]), float(rams[1, BALL_Y])
        if not (x > 0 and y > 0 and px > 0 and py > 0) or x - px <= 0 or x > g.last_x:
            return g.rest, 8.0, 0.0
        vx, vy = x - px, y - py
        ppx, ppy = float(rams[2, BALL_X]), float(rams[2, BALL_Y])
        if ppx > 0 and ppy > 0 and (py - ppy) * vy > 0 and px - ppx > 0:
            vy = (y - ppy) / 2  # two steps average out the ball's uneven per-frame moves, when no bounce came between
        if x >= g.hit_x:
            return y + self.aim(y), 0.0, self.aim(y)
        crossing, steps = self.predicted_crossing(x, y, vx, vy)
        return crossing + self.aim(crossing), steps, self.aim(crossing)

    def aim(self, crossing: float) -> float:
        """Paddle value minus ball y to aim at, for a ball crossing the paddle's line at ``crossing``."""
        g = self.geometry
        if g.steep_aims is None:
            return g.aim_offset
        low_ball = crossing > (g.top + g.bottom) / 2
        return g.steep_aims[0] if low_ball == g.send_low_balls_up else g.steep_aims[1]

    def _rollout(self, paddle: float, previous: float, push_before: int, pushes: tuple[int, ...], steps: int) -> float:
        """Paddle value after ``steps`` agent steps of ``pushes`` (then letting go), from the model."""
        w_p, w_previous, w_push, w_push_before, bias = self.PADDLE_MODEL
        low, high = self.PADDLE_RANGE
        for step in range(steps):
            u = pushes[step] if step < len(pushes) else 0
            moved = w_p * paddle + w_previous * previous + w_push * u + w_push_before * push_before + bias
            paddle, previous, push_before = min(max(moved, low), high), paddle, u
        return paddle

    @staticmethod
    @functools.cache
    def plans(horizon: int) -> list[tuple[int, ...]]:
        """Push sequences tried: every sequence of three steps (fine moves), and holding up or down (long moves)."""
        short = list(itertools.product((0, -1, 1), repeat=min(3, horizon)))
        held = [(u,) * k for u in (-1, 1) for k in range(4, horizon + 1)]
        return short + held

    def act_from_ram(self, rams: np.ndarray, actions: np.ndarray) -> int:
        target, steps, aim = self.target(rams)
        horizon = int(np.clip(np.ceil(steps), 1, 12))
        paddle, previous, push_before = float(rams[0, PADDLE]), float(rams[1, PADDLE]), paddle_push(actions[1])
        let_go = self._rollout(paddle, previous, push_before, (), horizon) - target
        if abs(let_go) <= self.tolerance or (steps <= self.late_steps and self._returns(aim + let_go)):
            # Close enough; or too late to fine-tune, and the ball will be returned anyway: late corrections are
            # where the model's errors lose points.
            return NOOP
        # The closest plan wins; among equals, the one with fewer presses, then the one that waits.
        best = min(
            (
                abs(self._rollout(paddle, previous, push_before, plan, horizon) - target),
                sum(map(abs, plan)),
                plan[0] != 0,
                plan,
            )
            for plan in self.plans(horizon)
        )
        push = best[3][0]
        low, high = self.PADDLE_RANGE
        if (push < 0 and paddle <= low + 1) or (push > 0 and paddle >= high - 1):
            # Pushing against the wall moves nothing now, and winds up the controller: the paddle then answers
            # the next push the other way late.
            return NOOP
        return UP if push < 0 else DOWN if push > 0 else NOOP

    def _returns(self, offset: float) -> bool:
        """Whether the paddle ``offset`` from the ball's y at its line returns the ball, with a margin."""
        low, high = self.geometry.hit_window
        return low + self.margin <= offset <= high - self.margin
