"""ICoPro on Pong and SB3's DQN on the proxy beside it, each for as long as a time budget allows, at the paper's sizes.

    bash benchmarks/gpu.sh                                    # on a CUDA machine: set up, then this for 8 minutes
    python benchmarks/gpu.py --budget-seconds 480 --out benchmarks/results/gpu_pong.json

ICoPro takes zoo_configs/icopro.yml's ``PongNoFrameskip-v4`` entry (the paper's 2M-step configuration: SB3's
``CnnPolicy``, i.e. NatureCNN; 5,000-step iterations, segments of 25 steps, 20 queries an iteration, propagation
over the last 64 iterations, 20-step returns, the frame buffer; the scripted RAM labeler), DQN zoo_configs/dqn.yml's
Atari entry. Both run at once, each in its own process, on ``--device`` (the GPU if there is one). Each stops at
the first env step past the budget; an iteration's training that has begun runs to its end, so wall time can
exceed the budget, and is reported.

Reported per algorithm: env steps/s and gradient steps/s (for ICoPro, propagation and finetune steps apart, and
both together), the true return reached (the raw game score: the mean of the last 10 training games, and of
``--eval-episodes`` greedy games after training), peak memory. ``--set key=value`` changes a hyperparameter in
whichever of the two configs has it, ``--set icopro.key=value`` (or ``dqn.``) sets it in one (a test runs this on a
CPU with tiny iterations and a budget of seconds).
"""

from __future__ import annotations

import argparse
import pathlib
import platform
import resource
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from typing import Any

import numpy as np
import torch as th
import yaml
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback

from sb3_icopro import ICoPro
from sb3_icopro.benchmark.reports import commit_hash, write_report
from sb3_icopro.callbacks import TrueRewardLoggerCallback, evaluate_true_reward
from sb3_icopro.envs.atari import make_atari_vec_env
from sb3_icopro.zoo.specs import build_from_spec

CONFIGS = pathlib.Path(__file__).resolve().parent.parent / "zoo_configs"
ENV_ID = "PongNoFrameskip-v4"
# Keys of rl-zoo3 entries that describe the env or the run, not the algorithm.
NOT_ALGORITHM_KEYS = ("env_wrapper", "eval_env_wrapper", "frame_stack", "policy", "n_timesteps")


class TimeBudget(BaseCallback):
    """Stops training at the first env step after ``seconds`` of training."""

    def __init__(self, seconds: float) -> None:
        super().__init__()
        self.seconds = seconds
        self.start = 0.0

    def _on_training_start(self) -> None:
        self.start = time.perf_counter()

    def _on_step(self) -> bool:
        return time.perf_counter() - self.start < self.seconds


def configs(overrides: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The ICoPro and DQN entries, with ``overrides`` applied where each has the key."""
    entries = {
        "icopro": yaml.safe_load((CONFIGS / "icopro.yml").read_text())[ENV_ID],
        "dqn": yaml.safe_load((CONFIGS / "dqn.yml").read_text())["atari"],
    }
    for name, value in overrides.items():
        algo, _, key = name.rpartition(".")
        owners = [entries[algo]] if algo in entries else [entry for entry in entries.values() if key in entry]
        if not owners:
            raise ValueError(f"--set {name}=...: neither zoo entry has {key!r} (icopro.{key}= or dqn.{key}= adds it)")
        for entry in owners:
            entry[key] = value
    return entries


def run(algo: str, entry: dict[str, Any], budget: float, seed: int, device: str, eval_episodes: int) -> dict[str, Any]:
    """Train one algorithm for ``budget`` seconds and measure it."""
    th.set_num_threads(max(th.get_num_threads() // 2, 1))  # two runs share the machine
    kwargs = {key: build_from_spec(value) for key, value in entry.items() if key not in NOT_ALGORITHM_KEYS}
    env = make_atari_vec_env(ENV_ID, seed=seed, ram_in_info=algo == "icopro")
    cls: Any = ICoPro if algo == "icopro" else DQN
    model = cls(entry["policy"], env, seed=seed, device=device, **kwargs)
    true_returns = TrueRewardLoggerCallback(stats_window_size=10)
    start = time.perf_counter()
    model.learn(int(float(entry["n_timesteps"])), callback=[TimeBudget(budget), true_returns])
    seconds = time.perf_counter() - start
    finetune = getattr(model, "n_finetune_updates", 0)
    evaluation = evaluate_true_reward(model, make_atari_vec_env(ENV_ID, seed=seed + 1000, training=False), eval_episodes)
    return {
        "algo": algo,
        "replay_buffer": type(model.replay_buffer).__name__,
        "features_extractor": type(model.q_net.features_extractor).__name__,
        "device": str(model.device),
        "hyperparameters": entry,
        "training_seconds": round(seconds, 1),
        "env_steps": model.num_timesteps,
        "env_steps_per_second": round(model.num_timesteps / seconds, 1),
        "gradient_steps": model._n_updates,
        "finetune_gradient_steps": finetune,
        "gradient_steps_per_second": round((model._n_updates + finetune) / seconds, 2),
        "iterations": getattr(model, "iteration", None),
        "labels": len(model.labeled_buffer) if hasattr(model, "labeled_buffer") else 0,
        "training_games": len(true_returns.true_returns),
        "true_return_last_10_training_games": float(np.mean(true_returns.true_returns)) if true_returns.true_returns else None,
        "true_return_greedy": evaluation.true_returns.tolist(),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "peak_gpu_memory_mb": round(th.cuda.max_memory_allocated() / 2**20, 1) if th.cuda.is_available() else None,
    }


def parse_overrides(pairs: list[str]) -> dict[str, Any]:
    overrides = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep:
            raise ValueError(f"--set takes key=value, got {pair!r}")
        overrides[key] = yaml.safe_load(value)
    return overrides


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--budget-seconds", type=float, default=480.0, help="training time of each run")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=3, help="greedy games after training")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="hyperparameter overrides (YAML values)")
    parser.add_argument("--out", type=pathlib.Path, default=None)
    args = parser.parse_args(argv)
    entries = configs(parse_overrides(args.set))
    with ProcessPoolExecutor(max_workers=2, mp_context=get_context("spawn")) as pool:
        futures = {
            algo: pool.submit(run, algo, entry, args.budget_seconds, args.seed, args.device, args.eval_episodes)
            for algo, entry in entries.items()
        }
        results = {algo: future.result() for algo, future in futures.items()}
    report = {
        "env": ENV_ID,
        "commit": commit_hash(),
        "machine": platform.processor() or platform.machine(),
        "gpu": th.cuda.get_device_name() if th.cuda.is_available() else None,
        "torch": th.__version__,
        "budget_seconds": args.budget_seconds,
        "overrides": args.set,
        **results,
    }
    write_report(report, args.out)


if __name__ == "__main__":
    main()
