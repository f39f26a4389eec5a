"""Scripted MinAtar players that read the grid: Breakout, Freeway (:class:`MinAtarFreewayExpert`, not the Atari one) and
Space Invaders here, Asterix and Seaquest in
:mod:`sb3_icopro.experts.minatar_hunt`.

Every expert reads one observation of :class:`~sb3_icopro.envs.minatar.MinAtarEnv`, channel-first ``(C, 10, 10)``
(or that flattened), ``obs[channel, row, column]`` with row 0 at the top, and acts in the game's minimal action set.
It also scores every action (:meth:`~sb3_icopro.experts.base.ScriptedExpert.action_values`): 0 for its own action,
less for an action that risks the game (a lost ball, a car, a bullet) or gives up progress, so that
:class:`~sb3_icopro.labelers.OracleLabeler` corrects the costliest mistakes of a segment first. MinAtar's hidden
state (move timers, spawn clocks) is not in the grid: each expert assumes the worst of it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from sb3_icopro.experts.base import ScriptedExpert

GRID = 10
DANGER = -100.0
"""The value of an action that may lose the game at the next step."""


class MinAtarExpert(ScriptedExpert):
    """A scripted player of one MinAtar game (see the module's doc); subclasses implement :meth:`grid_values`.

    ``channels`` is the game's channel count, ``action_names`` its minimal action set.
    """

    channels: ClassVar[int]
    action_names: ClassVar[tuple[str, ...]]

    def grid(self, observation: np.ndarray) -> np.ndarray:
        """The observation as a boolean ``(C, 10, 10)`` grid.

        :raises ValueError: for an observation of another game or shape
        """
        grid = np.asarray(observation)
        if grid.size != self.channels * GRID * GRID:
            raise ValueError(
                f"{type(self).__name__} reads a ({self.channels}, {GRID}, {GRID}) MinAtar grid, got shape {grid.shape}"
            )
        return grid.reshape(self.channels, GRID, GRID).astype(bool)

    def split_rows(self, observation: np.ndarray) -> tuple[np.ndarray, bool]:
        single = observation.size == self.channels * GRID * GRID
        return (observation[None], True) if single else (observation, False)

    def grid_values(self, grid: np.ndarray) -> np.ndarray:
        """(n_actions,) the value of each action in the state ``grid``: 0 at best, larger is better."""
        raise NotImplementedError

    def act_with_values(self, observation: np.ndarray, info: Mapping[str, Any]) -> tuple[int, np.ndarray]:
        values = np.asarray(self.grid_values(self.grid(observation)), dtype=np.float64)
        return int(np.argmax(values)), values - values.max()

    def act(self, observation: np.ndarray, info: Mapping[str, Any]) -> int:
        return self.act_with_values(observation, info)[0]

    def action_values(self, observation: np.ndarray, info: Mapping[str, Any]) -> np.ndarray:
        return self.act_with_values(observation, info)[1]


def cells(channel: np.ndarray) -> list[tuple[int, int]]:
    """(row, column) of every set cell of one channel."""
    return [(int(row), int(column)) for row, column in np.argwhere(channel)]


def heading(trail: np.ndarray, row: int, column: int, default: int) -> int:
    """+1 when the object at (row, column) moves right (its trail is on its left), -1 when left, else ``default``."""
    if column > 0 and trail[row, column - 1]:
        return 1
    if column < GRID - 1 and trail[row, column + 1]:
        return -1
    return default


class BreakoutExpert(MinAtarExpert):
    """Keeps the paddle under the ball: predicts where the ball comes down (bouncing off the walls, the ceiling and
    the bricks it breaks on the way) and how many steps that takes; an action is worth minus the moves the paddle
    would then lack.

    Channels: paddle 0 (row 9), ball 1, the ball's previous cell 2, bricks 3. Actions: NOOP, LEFT, RIGHT.
    """

    channels = 4
    action_names = ("NOOP", "LEFT", "RIGHT")
    MOVES: ClassVar[tuple[int, ...]] = (0, -1, 1)

    def landing(self, grid: np.ndarray) -> tuple[int, set[int]]:
        """(steps until the ball reaches the paddle's row, the paddle columns that return it then)."""
        ball, trail = cells(grid[1]), cells(grid[2])
        if not ball:
            return GRID * 4, set()
        y, x = ball[0]
        ty, tx = trail[0] if trail else (y, x)
        dx = int(np.sign(x - tx)) or (1 if x < GRID // 2 else -1)
        # dy = 0: the ball bounced this step, off the paddle (it rises) or off a brick above (it falls).
        dy = int(np.sign(y - ty)) or (-1 if y == GRID - 2 else 1)
        bricks = grid[3].copy()
        for step in range(1, 4 * GRID):
            new_x, new_y = x + dx, y + dy
            if not 0 <= new_x < GRID:
                new_x, dx = min(max(new_x, 0), GRID - 1), -dx
            if new_y < 0:
                new_y, dy = 0, 1
            elif bricks[new_y, new_x]:
                bricks[new_y, new_x], new_y, dy = False, y, -dy  # the brick breaks, the ball turns back
            elif new_y == GRID - 1:
                return step, {x, new_x}  # the game returns the ball from either column
            x, y = new_x, new_y
        return 4 * GRID, set()

    def grid_values(self, grid: np.ndarray) -> np.ndarray:
        paddle = cells(grid[0])
        position = paddle[0][1] if paddle else GRID // 2
        steps, targets = self.landing(grid)
        if not targets:
            return np.zeros(3)
        values = np.zeros(3)
        for action, move in enumerate(self.MOVES):
            after = min(max(position + move, 0), GRID - 1)
            distance = min(abs(after - target) for target in targets)
            # Moves still needed beyond those left before the ball lands: each one short loses the ball.
            shortfall = max(0, distance - (steps - 1))
            values[action] = DANGER * shortfall - 0.01 * distance
        return values


class MinAtarFreewayExpert(MinAtarExpert):
    """Crosses Freeway: moves up when the lane above stays clear of cars while the chicken waits there, steps back
    when a car is about to reach its own lane, and otherwise waits.

    Channels: chicken 0 (column 4), cars 1, and the cell behind each car in channel 1 + its speed (2-6; a car of
    speed s moves a cell every s + 1 steps). Actions: NOOP, UP, DOWN. The chicken moves at most every 4 steps, so
    a lane is clear when no car can reach column 4 within ``wait`` steps.

    :param wait: steps the chicken may have to spend in a lane it enters
    """

    channels = 7
    action_names = ("NOOP", "UP", "DOWN")
    COLUMN = 4

    def __init__(self, wait: int = 5) -> None:
        self.wait = wait

    def arrival(self, grid: np.ndarray, row: int) -> int:
        """The fewest steps in which the car of ``row`` can stand in the chicken's column (0: it is there now)."""
        if row in (0, GRID - 1):
            return GRID * GRID  # the pavements have no cars
        columns = np.flatnonzero(grid[1, row])
        if len(columns) == 0:
            return GRID * GRID
        column = int(columns[0])
        if column == self.COLUMN:
            return 0
        trails = np.argwhere(grid[2:, row])
        if len(trails) == 0:
            return 1
        speed, behind = int(trails[0][0]) + 1, int(trails[0][1])
        direction = 1 if (column - behind) % GRID == 1 else -1
        distance = ((self.COLUMN - column) * direction) % GRID
        return (distance - 1) * (speed + 1) + 1

    def grid_values(self, grid: np.ndarray) -> np.ndarray:
        chicken = cells(grid[0])
        row = chicken[0][0] if chicken else GRID - 1
        up_clear = self.arrival(grid, row - 1) > self.wait if row > 0 else True
        here_danger = self.arrival(grid, row) <= 1
        down_clear = row == GRID - 1 or self.arrival(grid, row + 1) > 1
        values = np.array([0.0, 1.0 if up_clear else DANGER, -0.5])
        if here_danger:
            values[0] = DANGER
            values[2] = 0.5 if down_clear else DANGER
        elif not down_clear:
            values[2] = DANGER
        return values


class SpaceInvadersExpert(MinAtarExpert):
    """Dodges the enemy bullets, moves under the nearest column where a shot would meet an alien and fires.

    A shot climbs a row a step while the block of aliens steps sideways every ``min(aliens left, 12)`` steps (their
    direction is in channels 2 and 3), so a column is worth firing up when an alien will be in it as the shot gets
    to its row. Channels: cannon 0 (row 9), aliens 1 (2 when they move left, 3 when right), friendly bullets 4,
    enemy bullets 5 (they fall a row a step). Actions: NOOP, LEFT, RIGHT, FIRE.
    """

    channels = 6
    action_names = ("NOOP", "LEFT", "RIGHT", "FIRE")
    MOVES: ClassVar[tuple[int, ...]] = (0, -1, 1, 0)

    @staticmethod
    def shot_hits(aliens: np.ndarray, direction: int, column: int) -> bool:
        """Whether a shot fired now up ``column`` would meet an alien (the block's wall turns aside)."""
        period = max(1, min(int(aliens.sum()), 12))
        for row in range(GRID - 2, -1, -1):
            source = column - direction * ((GRID - 2 - row) // period)
            if 0 <= source < GRID and aliens[row, source]:
                return True
        return False

    def grid_values(self, grid: np.ndarray) -> np.ndarray:
        cannon = cells(grid[0])
        position = cannon[0][1] if cannon else GRID // 2
        aliens, enemy_bullets = grid[1], grid[5]
        direction = -1 if grid[2].any() else 1
        columns = [column for column in range(GRID) if self.shot_hits(aliens, direction, column)]
        if not columns:
            columns = np.flatnonzero(aliens.any(axis=0)).tolist() or [position]
        target = min(columns, key=lambda column: abs(column - position))
        reloading = bool(grid[4, 4:].any())  # a shot of the last few steps: the cannon cools down 5 steps
        values = np.zeros(4)
        for action, move in enumerate(self.MOVES):
            after = min(max(position + move, 0), GRID - 1)
            value = -float(abs(after - target))
            if enemy_bullets[GRID - 2, after] or aliens[GRID - 1, after]:
                value += DANGER
            elif enemy_bullets[GRID - 3, after]:
                value += DANGER / 10  # hit next step unless it moves then
            if action == 3 and position in columns and not reloading:
                value += 2.0
            values[action] = value
        return values
