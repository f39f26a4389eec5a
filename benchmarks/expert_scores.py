"""Measure the scripted experts' true returns, beside a trivial baseline for each task, and write them as JSON.

    python benchmarks/expert_scores.py                      # every task, about 5 minutes on 2 cores
    python benchmarks/expert_scores.py --tasks pong --episodes 5

Tasks: ``highway-fast`` (highway-fast-v0, its default config and reward), ``highway-reference`` (highway-v0 in the
ICoPro reference setting, highway-env's own reward), ``highway-fast-proxy`` (``sb3_icopro/HighwayFastProxy-v0``,
the project's true reward), ``pong`` and ``freeway`` (SB3's AtariWrapper, raw game score of whole games), and the
continuous-action tasks ``pendulum-spin`` (``sb3_icopro/PendulumSpinProxy-v1``) and ``highway-continuous``
(``sb3_icopro/HighwayContinuousProxy-v0``), true reward, where the labelers' own policies are measured too: the
expert, and the expert whose action is replaced by a uniformly random one in 30% of the steps (what the ``noisy``
labeler answers), beside a policy that pursues the proxy (Pendulum) or does nothing.
MinAtar: ``minatar-<game>`` (``sb3_icopro/MinAtar<Game>Proxy-v1``, true return: the game's score) measures the
expert, the noisy labeler's policy and a uniformly random one; ``minatar-freeway-no_hit`` and
``minatar-asterix-survival`` put the misleading proxy on and measure, beside the expert, the policy that proxy
pays for (the proxy returns are recorded as ``proxy_mean``).
Episode ``i`` uses seed ``i``. The experts play with ``role="policy"``.

    python benchmarks/expert_scores.py --tasks minatar-asterix minatar-breakout minatar-freeway minatar-seaquest \
        minatar-space_invaders minatar-freeway-no_hit minatar-asterix-survival \
        --out benchmarks/results/minatar_experts.json
"""

from __future__ import annotations

import argparse
import json
import pathlib
import platform
import sys
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_icopro.envs.highway import REFERENCE_CONFIG, labeler_config
from sb3_icopro.experts import FreewayExpert, HighwayContinuousExpert, HighwayExpert, PendulumExpert, PongExpert

RESULTS = pathlib.Path(__file__).resolve().parent / "results" / "expert_scores.json"
CONTINUOUS_IDS = {
    "pendulum-spin": "sb3_icopro/PendulumSpinProxy-v1",
    "highway-continuous": "sb3_icopro/HighwayContinuousProxy-v0",
}
NOISE = 0.3  # the noisy labeler's random_action_prob


Policy = Callable[[Any, dict[str, Any]], Any]


def noisy(policy: Policy, space: gym.spaces.Box | gym.spaces.Discrete, prob: float, seed: int) -> Policy:
    """``policy`` with its action replaced, with probability ``prob``, by one drawn uniformly from ``space``."""
    rng = np.random.default_rng(seed)

    def act(observation: Any, info: dict[str, Any]) -> Any:
        if rng.random() < prob:
            if isinstance(space, gym.spaces.Discrete):
                return int(rng.integers(space.n))
            return rng.uniform(space.low, space.high).astype(space.dtype)
        return policy(observation, info)

    return act


def minatar_task(task: str) -> tuple[str, str]:
    """(game, proxy) of a ``minatar-<game>[-<proxy>]`` task."""
    game, _, proxy = task.removeprefix("minatar-").partition("-")
    return game, proxy or "score"


def make_env(task: str) -> gym.Env:
    if task.startswith("minatar-"):
        from sb3_icopro.envs.minatar import make_minatar_env

        game, proxy = minatar_task(task)
        return make_minatar_env(game, proxy)
    if task in CONTINUOUS_IDS:
        import sb3_icopro.envs  # registers sb3_icopro/...

        return gym.make(CONTINUOUS_IDS[task])
    if task.startswith("highway"):
        import highway_env  # noqa: F401  (registers the ids)

        if task == "highway-fast":
            return gym.make("highway-fast-v0")
        if task == "highway-reference":
            return gym.make("highway-v0", config=REFERENCE_CONFIG)
        import sb3_icopro.envs  # noqa: F401  (registers sb3_icopro/...)

        return gym.make("sb3_icopro/HighwayFastProxy-v0")
    import ale_py
    from stable_baselines3.common.atari_wrappers import AtariWrapper

    from sb3_icopro.envs.atari_ram import AtariRamInfoWrapper

    gym.register_envs(ale_py)
    game = {"pong": "Pong", "freeway": "Freeway"}[task]
    # Whole games, raw score: no life-loss episodes, no clipping.
    return AtariRamInfoWrapper(AtariWrapper(gym.make(f"{game}NoFrameskip-v4"), terminal_on_life_loss=False, clip_reward=False))


def policies(task: str, env: gym.Env) -> dict[str, Policy]:
    """The expert and a trivial baseline for ``task`` (and the noisy labeler's policy, for continuous actions)."""
    if task.startswith("minatar-"):
        return minatar_policies(task, env)
    if task in CONTINUOUS_IDS:
        space = env.action_space
        assert isinstance(space, gym.spaces.Box)
        if task == "pendulum-spin":
            expert: Any = PendulumExpert()
            # The proxy's optimum: full torque along the motion, which spins the pendulum ever faster.
            baseline = ("proxy: spin", lambda observation, info: np.array([2.0 if observation[2] >= 0 else -2.0], np.float32))
        else:
            expert = HighwayContinuousExpert.from_config(labeler_config(fast=True))
            baseline = ("zero action", lambda observation, info: np.zeros(2, np.float32))
        return {
            "expert": expert.act,
            f"noisy {NOISE:.0%}": noisy(expert.act, space, NOISE, seed=0),
            baseline[0]: baseline[1],
            # The floor of a normalised score: (return - random) / (expert - random).
            "random": noisy(expert.act, space, 1.0, seed=0),
        }
    if task.startswith("highway"):
        expert = HighwayExpert.from_env(env)
        return {"expert": expert.act, "always IDLE": lambda observation, info: 1}
    if task == "pong":
        pong = PongExpert(role="policy")
        return {"expert": pong.act}
    freeway = FreewayExpert(role="policy")
    return {"expert": freeway.act, "always UP": lambda observation, info: 1}


def minatar_policies(task: str, env: gym.Env) -> dict[str, Policy]:
    """A MinAtar game's expert, with the noisy labeler's policy and a random one; on a misleading proxy, the
    expert and the policy that proxy pays for."""
    from sb3_icopro.experts import MINATAR_EXPERTS, AsterixExpert

    game, proxy = minatar_task(task)
    expert = MINATAR_EXPERTS[game]()
    space = env.action_space
    assert isinstance(space, gym.spaces.Discrete)
    if proxy == "no_hit":
        return {"expert": expert.act, "proxy-optimal: always NOOP": lambda observation, info: 0}
    if proxy == "survival":
        return {"expert": expert.act, "proxy-optimal: dodge only": AsterixExpert(seek_gold=False).act}
    return {
        "expert": expert.act,
        f"noisy {NOISE:.0%}": noisy(expert.act, space, NOISE, seed=0),
        "random": noisy(expert.act, space, 1.0, seed=0),
    }


def run_episode(env: gym.Env, policy: Policy, seed: int, true_return_key: str | None) -> dict[str, float]:
    observation, info = env.reset(seed=seed)
    done, total, steps, speeds = False, 0.0, 0, []
    while not done:
        observation, reward, terminated, truncated, info = env.step(policy(observation, info))
        total, steps, done = total + float(reward), steps + 1, terminated or truncated
        if "speed" in info:
            speeds.append(float(info["speed"]))
    episode = {"return": float(info[true_return_key]) if true_return_key else total, "steps": steps}
    if "proxy_episode_return" in info:
        episode["proxy_return"] = float(info["proxy_episode_return"])
    if "crashed" in info:
        episode["crashed"] = float(info["crashed"])
        episode["speed"] = float(np.mean(speeds))
    return episode


def summarise(episodes: list[dict[str, float]], seconds: float) -> dict[str, Any]:
    returns = np.array([episode["return"] for episode in episodes])
    summary: dict[str, Any] = {
        "episodes": len(episodes),
        "mean": round(float(returns.mean()), 3),
        "std": round(float(returns.std()), 3),
        "min": round(float(returns.min()), 3),
        "max": round(float(returns.max()), 3),
        "steps": int(sum(episode["steps"] for episode in episodes)),
        "seconds": round(seconds, 1),
        "returns": [round(float(value), 3) for value in returns],
    }
    if "proxy_return" in episodes[0]:
        summary["proxy_mean"] = round(float(np.mean([episode["proxy_return"] for episode in episodes])), 3)
    if "crashed" in episodes[0]:
        summary["crash_rate"] = round(float(np.mean([episode["crashed"] for episode in episodes])), 3)
        summary["mean_speed"] = round(float(np.mean([episode["speed"] for episode in episodes])), 2)
    return summary


def machine() -> dict[str, str]:
    """Where a task was measured (tasks measured before this was recorded per task share the file's ``machine``)."""
    return {"python": platform.python_version(), "platform": platform.platform(), **versions()}


def versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    found = {}
    for package in ("highway-env", "ale-py", "minatar", "gymnasium", "stable-baselines3"):
        try:
            found[package] = version(package)
        except PackageNotFoundError:
            continue
    return found


DEFAULT_EPISODES = {
    "highway-fast": 30,
    "highway-reference": 20,
    "highway-fast-proxy": 20,
    "pong": 20,
    "freeway": 20,
    "pendulum-spin": 20,
    "highway-continuous": 20,
    **{f"minatar-{game}": 50 for game in ("asterix", "breakout", "freeway", "seaquest", "space_invaders")},
    "minatar-freeway-no_hit": 50,
    "minatar-asterix-survival": 50,
}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=list(DEFAULT_EPISODES), choices=list(DEFAULT_EPISODES))
    parser.add_argument("--episodes", type=int, default=None, help="episodes per task (default: per task)")
    parser.add_argument("--baselines", action=argparse.BooleanOptionalAction, default=True)
    parser.add_argument("--out", type=pathlib.Path, default=RESULTS)
    args = parser.parse_args(argv)

    results: dict[str, Any] = json.loads(args.out.read_text()) if args.out.exists() else {}
    results.setdefault("tasks", {})
    for task in args.tasks:
        env = make_env(task)
        n_episodes = args.episodes or DEFAULT_EPISODES[task]
        proxied = task == "highway-fast-proxy" or task in CONTINUOUS_IDS or task.startswith("minatar-")
        key = "true_episode_return" if proxied else None
        command = "python benchmarks/expert_scores.py " + " ".join(argv if argv is not None else sys.argv[1:])
        results["tasks"][task] = {"command": command.strip(), "date": time.strftime("%Y-%m-%d"), "machine": machine()}
        for name, policy in policies(task, env).items():
            if name != "expert" and not name.startswith("noisy") and not args.baselines:
                continue
            start = time.time()
            episodes = [run_episode(env, policy, seed, key) for seed in range(n_episodes)]
            summary = summarise(episodes, time.time() - start)
            results["tasks"][task][name] = summary
            print(
                f"{task:20s} {name:12s} {summary['mean']:8.2f} +- {summary['std']:6.2f} over {n_episodes} episodes "
                f"({summary['seconds']:.0f} s)",
                flush=True,
            )
        env.close()
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
