"""What ICoPro costs next to SB3's DQN: same env, same collection, same number of propagation gradient steps.

    python benchmarks/cost.py --task cartpole-zero --out benchmarks/results/cost_cartpole-zero.json
    python benchmarks/cost.py --task pong --iterations 3 --out benchmarks/results/cost_pong.json

The task's own ICoPro settings are used (benchmarks/tasks.py), with a fixed number of propagation gradient steps.
Both are measured by this one command, one after the other, each in a fresh process (so each peak memory is its
own). DQN is
configured to collect the same iterations (``train_freq = steps_per_iteration``) and make the same gradient steps
per iteration as ICoPro's propagation phase; ICoPro's finetune phase comes on top and is reported apart.
"""

from __future__ import annotations

import argparse
import functools
import json
import pathlib
import platform
import resource
import sys
import time
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from typing import Any

import torch as th
from stable_baselines3 import DQN

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from run import commit_hash
from tasks import TASKS

from sb3_icopro import ICoPro, OracleLabeler

PHASES = ("query_labels", "finetune_phase", "sync_target_network", "propagation_phase")


def timed(model: Any, names: tuple[str, ...], seconds: dict[str, float]) -> None:
    """Wrap ``model``'s methods so their time adds up in ``seconds``."""
    for name in names:
        method = getattr(model, name)

        @functools.wraps(method)
        def wrapper(*args: Any, _method: Any = method, _name: str = name, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return _method(*args, **kwargs)
            finally:
                seconds[_name] += time.perf_counter() - start

        setattr(model, name, wrapper)


def measure(
    algo: str, task_name: str, iterations: int, gradient_steps: int, seed: int, task_encoder: bool = True
) -> dict[str, Any]:
    task = TASKS[task_name]
    params = task.hyperparams
    steps = params["steps_per_iteration"]
    common = dict(learning_rate=1e-4, batch_size=128, gamma=0.99, seed=seed, buffer_size=params["buffer_size"])
    if task_encoder and task.policy_kwargs:
        common["policy_kwargs"] = task.policy_kwargs
    seconds: dict[str, float] = defaultdict(float)
    if algo == "icopro":
        kwargs = {**params, "gradient_steps": gradient_steps, **common}
        labeler = OracleLabeler(task.make_expert("labeler"))
        model: Any = ICoPro(task.policy, task.make_env(seed, True), labeler=labeler, **kwargs)
        timed(model, PHASES, seconds)
    else:
        model = DQN(
            task.policy,
            task.make_env(seed, True),
            train_freq=(steps, "step"),
            gradient_steps=gradient_steps,
            learning_starts=0,
            target_update_interval=steps,
            n_steps=params["n_steps"],
            exploration_initial_eps=0.001,
            exploration_final_eps=0.001,
            **common,
        )
        timed(model, ("train",), seconds)
    start = time.perf_counter()
    model.learn(iterations * steps)
    total = time.perf_counter() - start
    training = sum(seconds.values())
    return {
        "algo": algo,
        "features_extractor": type(model.q_net.features_extractor).__name__,
        "env_steps": model.num_timesteps,
        "gradient_steps": model._n_updates,
        "finetune_gradient_steps": getattr(model, "n_finetune_updates", 0),
        "labels": len(model.labeled_buffer) if hasattr(model, "labeled_buffer") else 0,
        "total_seconds": round(total, 2),
        "collection_seconds": round(total - training, 2),
        "phase_seconds": {name: round(value, 2) for name, value in seconds.items()},
        "seconds_per_env_step": total / model.num_timesteps,
        "seconds_per_gradient_step": seconds.get("propagation_phase", seconds.get("train", 0.0)) / max(model._n_updates, 1),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", choices=list(TASKS), default="cartpole-zero")
    parser.add_argument("--iterations", type=int, default=5)
    parser.add_argument("--gradient-steps", type=int, default=200, help="propagation gradient steps per iteration")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--sb3-encoder",
        action="store_true",
        help="use SB3's default features extractor (NatureCNN for images), not the task's",
    )
    parser.add_argument("--out", type=pathlib.Path, default=None)
    args = parser.parse_args(argv)
    results = {}
    for algo in ("dqn", "icopro"):
        with ProcessPoolExecutor(max_workers=1, mp_context=get_context("spawn")) as pool:
            results[algo] = pool.submit(
                measure, algo, args.task, args.iterations, args.gradient_steps, args.seed, not args.sb3_encoder
            ).result()
    dqn, icopro = results["dqn"], results["icopro"]
    report = {
        "task": args.task,
        "commit": commit_hash(),
        "machine": f"{platform.processor() or platform.machine()}, {th.get_num_threads()} torch threads",
        "iterations": args.iterations,
        "dqn": dqn,
        "icopro": icopro,
        "ratio_icopro_over_dqn": {
            "seconds_per_env_step": round(icopro["seconds_per_env_step"] / dqn["seconds_per_env_step"], 2),
            "seconds_per_gradient_step": round(icopro["seconds_per_gradient_step"] / dqn["seconds_per_gradient_step"], 2),
        },
    }
    text = json.dumps(report, indent=2)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
