"""Scripted MinAtar players that move in two dimensions among things that drift along the rows: Asterix and
Seaquest (the grid conventions are those of :mod:`sb3_icopro.experts.minatar`)."""

from __future__ import annotations

import numpy as np

from sb3_icopro.experts.minatar import DANGER, GRID, MinAtarExpert, cells, heading

# (row change, column change) of NOOP, LEFT, UP, RIGHT, DOWN (and FIRE, which does not move).
STEPS: dict[str, tuple[int, int]] = {
    "NOOP": (0, 0),
    "LEFT": (0, -1),
    "UP": (-1, 0),
    "RIGHT": (0, 1),
    "DOWN": (1, 0),
    "FIRE": (0, 0),
}

# The value of standing at an edge column (or next to one) of an empty row, where enemies come in.
EDGE_RISK = {0: DANGER / 4, GRID - 1: DANGER / 4, 1: DANGER / 10, GRID - 2: DANGER / 10}

STICKY_RISK = DANGER / 10
"""The value of an action whose repetition (MinAtar repeats the last action with probability 0.1) meets danger."""


def moved(position: tuple[int, int], action: str, top_row: int) -> tuple[int, int]:
    """(row, column) after ``action`` from ``position``, kept in rows ``top_row``-8 and columns 0-9."""
    row_change, column_change = STEPS[action]
    return min(max(position[0] + row_change, top_row), GRID - 2), min(max(position[1] + column_change, 0), GRID - 1)


def drifting(grid: np.ndarray, channel: int, trail: int) -> list[tuple[int, int, int]]:
    """(row, column, direction) of the objects of ``channel``, their direction read from the trail channel (an
    object with no trail yet came in at an edge and moves away from it)."""
    return [(row, column, heading(grid[trail], row, column, 1 if column == 0 else -1)) for row, column in cells(grid[channel])]


def threatened(objects: list[tuple[int, int, int]], reach: int) -> set[tuple[int, int]]:
    """The cells the objects can be in within ``reach`` moves (each moves at most a cell a step, along its row)."""
    return {(row, column + k * direction) for row, column, direction in objects for k in range(reach + 1)}


class AsterixExpert(MinAtarExpert):
    """Dodges the enemies and fetches the gold: an action that moves next to an enemy's path scores
    :data:`~sb3_icopro.experts.minatar.DANGER`, one that leaves no safe move after it half of that, and the rest
    score by the distance to the nearest gold (``seek_gold``) or to the nearest enemy (further is better).

    Channels: player 0, enemies 1, the cell behind each enemy or gold 2, gold 3. Actions: NOOP, LEFT, UP, RIGHT,
    DOWN; the player stays in rows 1-8.

    :param seek_gold: fetch gold (the true score); ``False`` only dodges, as an agent of the survival proxy would
    """

    channels = 4
    action_names = ("NOOP", "LEFT", "UP", "RIGHT", "DOWN")

    def __init__(self, seek_gold: bool = True) -> None:
        self.seek_gold = seek_gold

    @staticmethod
    def move(position: tuple[int, int], action: str) -> tuple[int, int]:
        return moved(position, action, top_row=1)  # the player stays in rows 1-8

    def grid_values(self, grid: np.ndarray) -> np.ndarray:
        player = cells(grid[0])
        position = player[0] if player else (5, 5)
        enemies, gold = drifting(grid, 1, 2), drifting(grid, 3, 2)
        near, later = threatened(enemies, 1), threatened(enemies, 2)
        values = np.zeros(len(self.action_names))
        for index, action in enumerate(self.action_names):
            after = self.move(position, action)
            if after in near:
                values[index] = DANGER
                continue
            if all(self.move(after, second) in later for second in self.action_names):
                values[index] = DANGER / 2
                continue
            sticky = STICKY_RISK if self.move(after, action) in later else 0.0  # a sticky action repeats this one
            if not (grid[1, after[0]].any() or grid[3, after[0]].any()) and after[1] in EDGE_RISK:
                # Something may come in at the edge of an empty row (the spawn clock is hidden) and move at once.
                values[index] = EDGE_RISK[after[1]]
                continue
            if self.seek_gold and gold:
                values[index] = sticky - min(
                    abs(after[0] - row) + abs(after[1] - (column + direction)) for row, column, direction in gold
                )
            elif enemies:
                values[index] = sticky + 0.1 * min(
                    min(abs(after[0] - row) + abs(after[1] - column), 4) for row, column, _ in enemies
                )
        return values


class SeaquestExpert(MinAtarExpert):
    """Shoots what swims in its row, dodges the rest, gathers divers and surfaces for air when it has one.

    It surfaces when the oxygen gauge is down to ``low_oxygen`` tenths and a diver is aboard, or with six divers
    (the bonus); otherwise it never rises to row 0, where arriving without a diver ends the game. Below, it goes to
    the row of the nearest enemy (a diver first, while fewer than six are aboard), turns to face it and fires.

    Channels: the sub's front 0 and back 1, friendly bullets 2, the cell behind each moving thing 3, enemy bullets 4,
    fish 5, enemy subs 6, the oxygen gauge 7 and the diver count 8 (row 9), divers 9. Actions: NOOP, LEFT, UP,
    RIGHT, DOWN, FIRE; the sub moves in rows 0-8.

    :param low_oxygen: the gauge (0-10, a tenth is 20 steps of air) at which it surfaces
    """

    channels = 10
    action_names = ("NOOP", "LEFT", "UP", "RIGHT", "DOWN", "FIRE")
    FIRE = 5

    def __init__(self, low_oxygen: int = 3) -> None:
        self.low_oxygen = low_oxygen

    @staticmethod
    def move(position: tuple[int, int], action: str) -> tuple[int, int]:
        return moved(position, action, top_row=0)  # the sub may surface

    def grid_values(self, grid: np.ndarray) -> np.ndarray:
        front, back = cells(grid[0]), cells(grid[1])
        position = front[0] if front else (0, 5)
        facing = 1 if not back or back[0][1] < position[1] else -1
        oxygen, divers = int(grid[7, GRID - 1].sum()), int(grid[8, GRID - 1].sum())
        enemies = drifting(grid, 5, 3) + drifting(grid, 6, 3)
        bullets = [(row, column, direction) for row, column in cells(grid[4]) for direction in (-1, 1)]
        danger = threatened(enemies, 1) | threatened(bullets, 1)
        danger_later = threatened(enemies, 2) | threatened(bullets, 2)
        surface = (divers > 0 and oxygen <= self.low_oxygen) or divers == 6
        swimmers = drifting(grid, 9, 3) if divers < 6 else []
        goals = swimmers or enemies
        goal = min(goals, key=lambda g: abs(g[0] - position[0]) + abs(g[1] - position[1]), default=None)
        values = np.zeros(len(self.action_names))
        for index, action in enumerate(self.action_names):
            after = self.move(position, action)
            if after in danger:
                values[index] = DANGER
            elif surface:
                values[index] = -after[0]
            elif after[0] == 0 and position[0] > 0:
                values[index] = DANGER if divers == 0 else DANGER / 4  # surfacing without cause costs a diver
            elif goal is not None:
                values[index] = -abs(after[0] - goal[0]) - 0.1 * abs(after[1] - goal[1])
                if goal[0] == position[0] and (goal[1] - position[1]) * facing > 0 and not swimmers:
                    values[index] += 3.0 if index == self.FIRE else 0.0
            else:
                values[index] = -abs(after[0] - 4)  # wait mid-depth for the next enemy
            if after[0] > 0:
                values[index] += EDGE_RISK.get(after[1], 0.0)  # enemies come in at the edges, on a hidden clock
            repeated = self.move(after, action)  # a sticky action repeats this one next step
            if repeated in danger_later or (repeated[0] == 0 < after[0] and divers == 0 and not surface):
                values[index] += STICKY_RISK
        return values
