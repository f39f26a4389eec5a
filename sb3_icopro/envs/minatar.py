"""MinAtar (Young and Tian 2019): Atari at small scale, with named proxy rewards per game.

Five games (Asterix, Breakout, Freeway, Seaquest, Space Invaders) on a 10x10 grid with one boolean channel per kind
of object, pure numpy. :class:`MinAtarEnv` plays one with its minimal action set and MinAtar's defaults (sticky
actions with probability 0.1, difficulty ramping), observations channel-first ``(C, 10, 10)`` uint8 in {0, 1}, and
a time limit (``max_episode_steps``, 2500 by default: Freeway's own clock, which it reports as a truncation, not a
termination). :func:`make_minatar_env` puts a proxy of :data:`MINATAR_PROXIES` on it; the game's score stays the
true reward in ``info`` (:class:`~sb3_icopro.envs.proxy.ProxyRewardWrapper`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from sb3_icopro.envs.proxy import ProxyFn, ProxyRewardWrapper, sign_reward

GAMES: dict[str, str] = {
    "asterix": "Asterix",
    "breakout": "Breakout",
    "freeway": "Freeway",
    "seaquest": "Seaquest",
    "space_invaders": "SpaceInvaders",
}
"""MinAtar's module name of each game -> its title (the Gymnasium ids are ``sb3_icopro/MinAtar<Title>Proxy-v1``)."""

ACTION_LETTER_NAMES = {"n": "NOOP", "l": "LEFT", "u": "UP", "r": "RIGHT", "d": "DOWN", "f": "FIRE"}
HIT_KEY = "chicken_hit"
"""Freeway's info key: whether a car hit the chicken during the step (it is then back on the bottom row)."""

# One colour per channel, in channel order (a cell shows its highest channel, as MinAtar's own display does).
PALETTE = np.array(
    [
        (255, 221, 0),  # the player: yellow
        (230, 25, 75),
        (128, 128, 128),
        (60, 180, 75),
        (0, 130, 200),
        (245, 130, 48),
        (145, 30, 180),
        (70, 240, 240),
        (240, 50, 230),
        (250, 190, 212),
    ],
    dtype=np.uint8,
)


def game_name(game: str) -> str:
    """MinAtar's module name of ``game``, given as that name or as its title (``"SpaceInvaders"``).

    :raises ValueError: for a game MinAtar does not have
    """
    for name, title in GAMES.items():
        if game in (name, title):
            return name
    raise ValueError(f"MinAtar has no game {game!r}; choose one of {sorted(GAMES)}")


class MinAtarEnv(gym.Env):
    """One MinAtar game as a Gymnasium env (see the module's doc).

    :param game: the game's module name or title (:data:`GAMES`)
    :param render_mode: ``"rgb_array"`` (default: :meth:`render` draws the grid in colour) or ``None``
    :param sticky_action_prob: the probability that the previous action repeats instead (MinAtar's 0.1)
    :param difficulty_ramping: whether the game speeds up as it goes (MinAtar's default)
    :param max_episode_steps: steps after which an episode is truncated; ``None`` for none
    :param cell_pixels: the side of a grid cell in rendered frames
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(
        self,
        game: str = "breakout",
        render_mode: str | None = "rgb_array",
        sticky_action_prob: float = 0.1,
        difficulty_ramping: bool = True,
        max_episode_steps: int | None = 2500,
        cell_pixels: int = 16,
    ) -> None:
        try:
            from minatar import Environment
        except ImportError as error:  # pragma: no cover - the envs extra installs it
            raise ImportError("MinAtar tasks need the minatar package: pip install 'sb3-icopro[envs]'") from error
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"MinAtarEnv renders only 'rgb_array' (or None), got {render_mode!r}")
        if max_episode_steps is not None and max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1 or None, got {max_episode_steps}")
        self.game_name = game_name(game)
        self.game = Environment(self.game_name, sticky_action_prob=sticky_action_prob, difficulty_ramping=difficulty_ramping)
        self.render_mode = render_mode
        self.max_episode_steps = max_episode_steps
        self.cell_pixels = cell_pixels
        self.action_set: list[int] = list(self.game.minimal_action_set())
        letters = self.game.env.action_map
        self.action_names = [ACTION_LETTER_NAMES[letters[action]] for action in self.action_set]
        self.channel_names = [name for name, _ in sorted(self.game.env.channels.items(), key=lambda item: item[1])]
        self.action_space = gym.spaces.Discrete(len(self.action_set))
        self.observation_space = gym.spaces.Box(0, 1, shape=(len(self.channel_names), 10, 10), dtype=np.uint8)
        self._steps = 0
        self._seeded = False

    def get_action_meanings(self) -> list[str]:
        """The names of the actions, in action order (as Atari envs name theirs)."""
        return list(self.action_names)

    def observation(self) -> np.ndarray:
        """The current grid, channel-first ``(C, 10, 10)`` uint8."""
        return np.ascontiguousarray(np.moveaxis(self.game.state(), -1, 0).astype(np.uint8))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None or not self._seeded:
            # MinAtar draws from its own RandomState (spawns, sticky actions): seed it from Gymnasium's generator.
            self.game.seed(int(self.np_random.integers(2**31 - 1)))
            self._seeded = True
        self.game.reset()
        self._steps = 0
        return self.observation(), {}

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        if not self.action_space.contains(int(action)):
            raise ValueError(f"Action {action!r} is not in {self.action_space}")
        info: dict[str, Any] = {}
        before = (self.game.env.pos, self.game.env.move_timer) if self.game_name == "freeway" else None
        reward, done = self.game.act(self.action_set[int(action)])
        self._steps += 1
        if before is not None:
            # Where the chicken would be without a car, after the action taken (a sticky one repeats the last).
            position, timer = before
            move = {"u": -1, "d": 1}.get(self.game.env.action_map[self.game.last_action], 0) if timer == 0 else 0
            expected = min(9, max(0, position + move))
            info[HIT_KEY] = bool(reward == 0 and self.game.env.pos == 9 and expected != 9)
        clock_ran_out = self.game_name == "freeway" and self.game.env.terminate_timer < 0
        terminated = bool(done) and not clock_ran_out
        truncated = clock_ran_out or (self.max_episode_steps is not None and self._steps >= self.max_episode_steps)
        return self.observation(), float(reward), terminated, bool(truncated and not terminated), info

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        """The grid in colour, ``(10 * cell_pixels, 10 * cell_pixels, 3)`` uint8; empty cells black."""
        if self.render_mode is None:
            return None
        return render_grid(self.observation(), self.cell_pixels)


def render_grid(observation: np.ndarray, cell_pixels: int = 16) -> np.ndarray:
    """An RGB image of a ``(C, 10, 10)`` grid: each cell the colour of its highest set channel, black if none.

    :param observation: the grid, channel-first
    :param cell_pixels: the side of a cell, in pixels
    """
    grid = np.asarray(observation).astype(bool)
    if grid.ndim != 3 or grid.shape[0] > len(PALETTE):
        raise ValueError(f"A MinAtar grid is (C <= {len(PALETTE)}, H, W), got shape {grid.shape}")
    top = np.where(grid.any(axis=0), grid.shape[0] - 1 - np.argmax(grid[::-1], axis=0), -1)
    image = np.where(top[..., None] >= 0, PALETTE[np.maximum(top, 0)], np.uint8(0)).astype(np.uint8)
    return np.repeat(np.repeat(image, cell_pixels, axis=0), cell_pixels, axis=1)


def survival_reward(obs: Any, action: Any, true_reward: float, terminated: bool, *_: Any) -> float:
    """1 for every step that does not lose the game, 0 for the one that does (a proxy that pays for surviving)."""
    return 0.0 if terminated else 1.0


def no_hit_reward(obs: Any, action: Any, true_reward: float, terminated: bool, truncated: bool, info: dict) -> float:
    """-1 when a car hits Freeway's chicken, else 0 (``info["chicken_hit"]``): pays for safety, not for crossing."""
    return -1.0 if info.get(HIT_KEY, False) else 0.0


@dataclass(frozen=True)
class MinAtarProxy:
    """A proxy reward of a MinAtar game.

    :param reward: the proxy function (:data:`~sb3_icopro.envs.proxy.ProxyFn`)
    :param note: what an agent that maximises it does, against the true reward (the game's score)
    """

    reward: ProxyFn
    note: str


_SCORE = MinAtarProxy(
    sign_reward,
    "The reference's Atari proxy, the sign-clipped score. Breakout, Asterix, Freeway and Space Invaders score 1 a "
    "point anyway, so there it is the true reward; in Seaquest it pays a surfacing bonus (up to 10) as 1, like a kill.",
)

MINATAR_PROXIES: dict[str, dict[str, MinAtarProxy]] = {
    "asterix": {
        "score": _SCORE,
        "survival": MinAtarProxy(
            survival_reward,
            "1 a step alive: a proxy-optimal agent dodges every enemy until the time limit and has no reason to "
            "fetch gold, which is the whole true score (benchmarks/results/minatar_experts.json: the expert's "
            "dodging alone, seek_gold=False, against the full expert).",
        ),
    },
    "breakout": {"score": _SCORE},
    "freeway": {
        "score": _SCORE,
        "no_hit": MinAtarProxy(
            no_hit_reward,
            "-1 when a car hits the chicken: the proxy-optimal agent never leaves the bottom row, where no car "
            "drives, and crosses nothing (true return 0, proxy return 0, the most it can get).",
        ),
    },
    "seaquest": {"score": _SCORE},
    "space_invaders": {"score": _SCORE},
}
"""game -> proxy name -> :class:`MinAtarProxy`. ``"score"`` (every game) is the default."""


def make_minatar_env(
    game: str = "breakout",
    proxy: str = "score",
    render_mode: str | None = "rgb_array",
    sticky_action_prob: float = 0.1,
    difficulty_ramping: bool = True,
    max_episode_steps: int | None = 2500,
) -> gym.Env:
    """A MinAtar game whose agent sees ``proxy`` (a name of :data:`MINATAR_PROXIES`), the score kept as the true
    reward (``info["true_reward"]``).

    :param game: the game (:data:`GAMES`)
    :param proxy: the proxy's name for that game
    :param render_mode: see :class:`MinAtarEnv`
    :param sticky_action_prob: see :class:`MinAtarEnv`
    :param difficulty_ramping: see :class:`MinAtarEnv`
    :param max_episode_steps: see :class:`MinAtarEnv`
    :raises ValueError: for an unknown game or a proxy the game does not have
    """
    name = game_name(game)
    proxies = MINATAR_PROXIES[name]
    if proxy not in proxies:
        raise ValueError(f"MinAtar {GAMES[name]} has no proxy {proxy!r}; choose one of {sorted(proxies)}")
    env = MinAtarEnv(name, render_mode, sticky_action_prob, difficulty_ramping, max_episode_steps)
    return ProxyRewardWrapper(env, proxies[proxy].reward)


def minatar_env_ids() -> dict[str, tuple[str, dict[str, Any]]]:
    """The Gymnasium ids of the games: ``sb3_icopro/MinAtar<Title>Proxy-v1`` -> (entry point, kwargs)."""
    return {
        f"sb3_icopro/MinAtar{title}Proxy-v1": ("sb3_icopro.envs.minatar:make_minatar_env", {"game": name})
        for name, title in GAMES.items()
    }
