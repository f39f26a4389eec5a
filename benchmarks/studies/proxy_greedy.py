"""What an agent that pursues the proxy reward alone learns on the continuous tasks: SAC trained on the proxy,
judged on the true return, beside SAC trained on the true reward with the same budget.

    python benchmarks/studies/proxy_greedy.py                          # Pendulum, 10k steps, seed 0: about 4 minutes
    python benchmarks/studies/proxy_greedy.py --tasks highway-continuous --steps 5000

SB3's SAC with its defaults, ``torch.set_num_threads(1)``; evaluation is deterministic, episode ``i`` of the
evaluation with seed ``1000 + i``. Writes ``benchmarks/studies/results/proxy_greedy.json``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import SAC

from sb3_icopro.envs import TRUE_EPISODE_RETURN_KEY  # (importing sb3_icopro.envs registers the ids)
from sb3_icopro.envs.proxy import PROXY_EPISODE_RETURN_KEY, ProxyRewardWrapper

RESULTS = pathlib.Path(__file__).resolve().parent / "results" / "proxy_greedy.json"
TASKS = {"pendulum-spin": "sb3_icopro/PendulumSpinProxy-v1", "highway-continuous": "sb3_icopro/HighwayContinuousProxy-v0"}


class TrueRewardAsReward(gym.Wrapper):
    """The proxy env with the true reward given to the agent (the ceiling a reward-trained agent reaches)."""

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, _, terminated, truncated, info = self.env.step(action)
        return obs, float(info["true_reward"]), terminated, truncated, info


def make_env(task: str, reward: str) -> gym.Env:
    env = gym.make(TASKS[task])
    assert any(isinstance(wrapper, ProxyRewardWrapper) for wrapper in _wrappers(env))
    return TrueRewardAsReward(env) if reward == "true" else env


def _wrappers(env: gym.Env) -> list[gym.Env]:
    found = [env]
    while isinstance(found[-1], gym.Wrapper):
        found.append(found[-1].env)
    return found


def evaluate(model: SAC, env: gym.Env, episodes: int) -> dict[str, Any]:
    true_returns, proxy_returns = [], []
    for episode in range(episodes):
        obs, info = env.reset(seed=1000 + episode)
        done = False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        true_returns.append(float(info[TRUE_EPISODE_RETURN_KEY]))
        proxy_returns.append(float(info[PROXY_EPISODE_RETURN_KEY]))
    return {
        "true_mean": round(float(np.mean(true_returns)), 2),
        "true_std": round(float(np.std(true_returns)), 2),
        "proxy_mean": round(float(np.mean(proxy_returns)), 2),
        "true_returns": [round(value, 2) for value in true_returns],
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=["pendulum-spin"], choices=list(TASKS))
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--out", type=pathlib.Path, default=RESULTS)
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    results: dict[str, Any] = json.loads(args.out.read_text()) if args.out.exists() else {}
    command = "python benchmarks/studies/proxy_greedy.py " + " ".join(argv if argv is not None else sys.argv[1:])
    for task in args.tasks:
        entry = results.setdefault(task, {})
        for reward in ("proxy", "true"):
            start = time.time()
            model = SAC("MlpPolicy", make_env(task, reward), seed=args.seed, verbose=0)
            model.learn(args.steps)
            scores = evaluate(model, make_env(task, "proxy"), args.episodes)
            seconds = round(time.time() - start)
            entry[f"sac_on_{reward}"] = {
                **scores,
                "steps": args.steps,
                "seed": args.seed,
                "seconds": seconds,
                "command": command.strip(),
                "date": time.strftime("%Y-%m-%d"),
            }
            print(f"{task} SAC on the {reward} reward, {args.steps} steps: {scores} ({seconds} s)", flush=True)
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
