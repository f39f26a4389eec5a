"""A Freeway player from the emulator RAM: go up, unless that walks into a car.

RAM addresses (``FreewayNoFrameskip-v4``, found by experiment, see ``docs/labelers.md``): the chicken's height
``ram[14]`` (6 at the bottom, about 176 when it scores and goes back to 6), the score ``ram[103]`` (BCD), and the
cars' x positions ``ram[108:118]``, one per lane from the bottom lane up, on a 160-wide road that wraps. The five
lower lanes drive right (x grows), the five upper ones left. Actions: NOOP 0, UP 1, DOWN 2; UP and DOWN move the
chicken 4 a step; a car that hits it pushes it down a lane and stuns it.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from sb3_icopro.experts.ram import RamExpert, Role

NOOP, UP, DOWN = 0, 1, 2
CHICKEN_Y, SCORE, CARS = 14, 103, slice(108, 118)
ROAD_WIDTH = 160


@dataclass(frozen=True)
class FreewayGeometry:
    """Where the lanes are and where a car meets the chicken, in RAM units (default AtariWrapper, 4 frames a step).

    :param lane_bottoms: chicken height at which each lane starts (bottom lane first); a lane ends where the next
        one starts, the top one at ``top``
    :param top: chicken height above the last lane
    :param hit_x: for right-going and for left-going cars, the car x range in which it hits a chicken in its lane
    :param chicken_step: how far UP or DOWN moves the chicken in one agent step
    """

    lane_bottoms: tuple[float, ...] = (12, 28, 44, 60, 76, 92, 108, 124, 140, 156)
    top: float = 173
    hit_x: tuple[tuple[float, float], tuple[float, float]] = ((40, 51), (40, 51))
    chicken_step: float = 4.0


@dataclass
class FreewayExpert(RamExpert):
    """Crosses Freeway: goes up unless a car would hit the chicken within the next few steps (see the module's doc).

    Each step it tries every sequence of ``lookahead`` actions, predicts the chicken's height and the cars (at the
    speed each has had over the last steps), and takes the first action of the sequence that climbs highest
    without a predicted hit (a hit costs more than any climb; an earlier one more than a later one).

    :param role: ``"labeler"`` (default: judge the actions of ICoPro queries) or ``"policy"`` (play); see
        :class:`~sb3_icopro.experts.ram.RamExpert`
    :param geometry: lanes and hit ranges
    :param lookahead: agent steps looked ahead
    :param margin_x: extra car x range counted as a hit, each side
    :param margin_y: extra chicken height counted as in a lane, each side (the chicken is taller than a point)
    """

    role: Role = "labeler"
    geometry: FreewayGeometry = field(default_factory=FreewayGeometry)
    lookahead: int = 3
    margin_x: float = 2.0
    margin_y: float = 2.0
    history_needed = 4

    def __post_init__(self) -> None:
        super().__init__(self.role)
        self._plans = np.array(list(itertools.product((UP, NOOP, DOWN), repeat=self.lookahead)), dtype=np.int64)

    def lanes_at(self, height: np.ndarray) -> np.ndarray:
        """(..., 10) whether a chicken at ``height`` overlaps each lane."""
        g = self.geometry
        bottoms = np.asarray(g.lane_bottoms, dtype=np.float64)
        tops = np.r_[bottoms[1:], g.top]
        height = np.asarray(height, dtype=np.float64)[..., None]
        return (height + self.margin_y >= bottoms) & (height - self.margin_y < tops)

    def car_speeds(self, rams: np.ndarray) -> np.ndarray:
        """(10,) cars' x change per agent step, over the history (the road wraps)."""
        steps = len(rams) - 1
        moved = (rams[0, CARS] - rams[-1, CARS] + ROAD_WIDTH // 2) % ROAD_WIDTH - ROAD_WIDTH // 2
        return moved / steps

    def act_from_ram(self, rams: np.ndarray, actions: np.ndarray) -> int:
        g = self.geometry
        height = float(rams[0, CHICKEN_Y])
        cars = rams[0, CARS].astype(np.float64)
        speeds = self.car_speeds(rams)
        moves = np.where(self._plans == UP, g.chicken_step, np.where(self._plans == DOWN, -g.chicken_step, 0.0))
        heights = np.maximum(height + np.cumsum(moves, axis=1), 6.0)  # (plans, steps)
        lows = np.array([g.hit_x[0][0] if k < 5 else g.hit_x[1][0] for k in range(10)]) - self.margin_x
        highs = np.array([g.hit_x[0][1] if k < 5 else g.hit_x[1][1] for k in range(10)]) + self.margin_x
        value = heights[:, -1].copy()
        hit_any = np.zeros(len(self._plans), dtype=bool)
        for step in range(self.lookahead):
            # The stretch of road each car sweeps during this step, against the hit range of its lane.
            start = cars + speeds * step
            end = start + speeds
            low_x, high_x = np.minimum(start, end), np.maximum(start, end)
            danger = np.zeros(10, dtype=bool)
            for shift in (-ROAD_WIDTH, 0, ROAD_WIDTH):
                danger |= (high_x + shift >= lows) & (low_x + shift <= highs)
            # The chicken is in a lane while it moves within the step: its height before and after.
            before = heights[:, step - 1] if step else np.full(len(self._plans), height)
            in_lane = self.lanes_at(before) | self.lanes_at(heights[:, step])
            hit = (in_lane & danger).any(axis=1) & ~hit_any
            value -= hit * (1000.0 - 10.0 * step)
            hit_any |= hit
        best = np.flatnonzero(value >= value.max() - 1e-9)
        first = self._plans[best, 0]
        return int(UP if UP in first else NOOP if NOOP in first else DOWN)
