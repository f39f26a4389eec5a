"""Can the task's network fit the labels a run collects? The finetune phase measured apart from learning.

    python benchmarks/studies/label_fit.py --task freeway --iterations 4 \
        --out benchmarks/studies/results/label_fit_freeway.json

Runs ICoPro for ``--iterations`` iterations with the task's settings and the ``expert`` labeler, then fits a fresh
copy of the task's network (same seed, same initial weights) to the labels held, once per finetune setting of the
grid (learning rate x ``correction_share``), for the task's ``finetune_max_epochs`` epochs without an early stop,
and reports how the greedy policy then fits the corrections and the "all good" labels apart
(:func:`~sb3_icopro.common.diagnostics.label_fit`). A setting that leaves the corrections unfit here cannot make
them stick in a run.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time
from typing import Any

import numpy as np
import torch as th

from sb3_icopro import ICoPro
from sb3_icopro.benchmark.reports import commit_hash
from sb3_icopro.benchmark.tasks import ALGOS, TASKS, algo_kwargs, make_labeler, policy_of
from sb3_icopro.common.diagnostics import label_fit

GRID = [(1e-4, None), (1e-4, 0.5), (1e-3, None), (1e-3, 0.5)]


def fit(
    task_name: str, iterations: int, seed: int, grid: list[tuple[float, float | None]], epochs: int | None = None
) -> dict[str, Any]:
    """Collect labels with ICoPro on the task, then refit a fresh network to them with each finetune setting."""
    task = TASKS[task_name]
    kwargs = algo_kwargs(task, ALGOS["icopro"])
    if epochs is not None:
        kwargs["finetune_max_epochs"] = epochs
    th.set_num_threads(1)
    env = task.make_env(seed, True)
    labeler = make_labeler(task, ALGOS["icopro"], "expert", env.action_space, seed=seed)
    model = ICoPro(policy_of(task, ALGOS["icopro"]), env, labeler=labeler, seed=seed, **kwargs)
    start = time.perf_counter()
    model.learn(iterations * kwargs["steps_per_iteration"])
    labels = model.labeled_buffer
    actions = labels.actions[: len(labels)]  # type: ignore[attr-defined]
    is_correction = labels.is_correction[: len(labels)] == 1  # type: ignore[attr-defined]
    report: dict[str, Any] = {
        "task": task_name,
        "seed": seed,
        "iterations": iterations,
        "labels": len(labels),
        "corrections": int(is_correction.sum()),
        "correction_actions": np.bincount(actions[is_correction], minlength=int(env.action_space.n)).tolist(),  # type: ignore[attr-defined]
        "all_good_actions": np.bincount(actions[~is_correction], minlength=int(env.action_space.n)).tolist(),  # type: ignore[attr-defined]
        "collect_seconds": round(time.perf_counter() - start, 1),
        "epochs": kwargs.get("finetune_max_epochs", 6000),
        "fits": [],
        "commit": commit_hash(),
    }
    for learning_rate, share in grid:
        fresh = ICoPro(
            policy_of(task, ALGOS["icopro"]),
            task.make_env(seed, True),
            seed=seed,
            **{**kwargs, "finetune_learning_rate": learning_rate, "finetune_target_accuracy": 1.0, "correction_share": share},
        )
        fresh.set_logger(model.logger)
        fresh.labeled_buffer = labels
        start = time.perf_counter()
        fresh.finetune_phase()
        result = label_fit(fresh.q_net, labels)
        assert result is not None
        report["fits"].append(
            {
                "finetune_learning_rate": learning_rate,
                "correction_share": share,
                **{key: None if np.isnan(value) else round(float(value), 4) for key, value in vars(result).items()},
                "seconds": round(time.perf_counter() - start, 1),
            }
        )
        print(json.dumps(report["fits"][-1]), flush=True)
    return report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--task", choices=[name for name, task in TASKS.items() if not task.continuous], default="cartpole-zero"
    )
    parser.add_argument("--iterations", type=int, default=4, help="ICoPro iterations that collect the labels")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--epochs", type=int, default=None, help="finetune epochs of each refit (default: the task's)")
    parser.add_argument("--out", type=pathlib.Path, default=None)
    args = parser.parse_args()
    report = fit(args.task, args.iterations, args.seed, GRID, args.epochs)
    text = json.dumps(report, indent=2)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
