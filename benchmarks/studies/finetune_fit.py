"""How well ICoProSAC's finetune phase fits its labels, per iteration, with each ``label_loss_space``.

    python benchmarks/studies/finetune_fit.py                                   # Pendulum, labels only, seed 0: ~3 min
    python benchmarks/studies/finetune_fit.py --algo icopro-sac --seed 1 --steps 5000

Trains a benchmark cell (:mod:`sb3_icopro.benchmark.tasks`: the task's zoo entry and labeler) for a few iterations once per
label loss and writes, per iteration, the finetune accuracy (the share of labels within ``label_tolerance`` after
the phase), its epochs and the deterministic action's mean on the newest states, to
``benchmarks/studies/results/finetune_fit_<task>_<algo>_seed<seed>.json``. Read in docs/results.md, "Continuous actions".
"""

from __future__ import annotations

import argparse
import csv
import json
import pathlib
import sys
import tempfile
import time
from typing import Any

from stable_baselines3.common.logger import configure

from sb3_icopro.benchmark.reports import commit_hash
from sb3_icopro.benchmark.run import model_arguments
from sb3_icopro.benchmark.spec import RunSpec
from sb3_icopro.benchmark.tasks import CONTINUOUS_TASKS, TASKS
from sb3_icopro.icopro_sac.icopro_sac import LABEL_LOSS_SPACES

RESULTS = pathlib.Path(__file__).parent / "results"


def fit_per_iteration(
    spec: RunSpec, steps: int, label_loss_space: str, overrides: dict[str, Any] | None = None
) -> list[dict[str, Any]]:
    """Train ``spec``'s model for ``steps`` env steps with ``label_loss_space`` (and ``overrides`` of its
    arguments); one record per iteration."""
    import torch as th

    th.set_num_threads(1)
    task = TASKS[spec.task]
    env = task.make_env(spec.seed, True)
    cls, policy, kwargs = model_arguments(spec, env.action_space)
    model = cls(policy, env, **{**kwargs, **(overrides or {}), "label_loss_space": label_loss_space})
    with tempfile.TemporaryDirectory() as folder:
        model.set_logger(configure(folder, ["csv"]))
        model.learn(steps)
        with open(pathlib.Path(folder) / "progress.csv") as log:
            rows = [row for row in csv.DictReader(log) if row.get("labels/total")]
    return [
        {
            "env_steps": int(row["time/total_timesteps"]),
            "labels": int(row["labels/total"]),
            "finetune_accuracy": round(float(row["train/finetune_accuracy"]), 3),
            "finetune_epochs": int(row["train/finetune_epochs"]),
            "greedy_mean_0": round(float(row["diagnostics/greedy_mean_0"]), 3),
        }
        for row in rows
    ]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="pendulum-spin", choices=CONTINUOUS_TASKS)
    parser.add_argument("--algo", default="labels-only-sac", choices=["icopro-sac", "labels-only-sac"])
    parser.add_argument("--labeler", default="expert")
    parser.add_argument("--budget", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--finetune-max-epochs", type=int, default=None, help="default: the task's (ICoProSAC's 1000)")
    parser.add_argument("--out", type=pathlib.Path, default=None)
    args = parser.parse_args(argv)

    spec = RunSpec(args.task, args.algo, args.labeler, args.budget, args.seed, "full")
    result: dict[str, Any] = {
        "command": "python benchmarks/studies/finetune_fit.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "date": time.strftime("%Y-%m-%d"),
        "commit": commit_hash(),
        "spec": vars(args) | {"out": None},
    }
    for space in LABEL_LOSS_SPACES:
        start = time.time()
        overrides = {} if args.finetune_max_epochs is None else {"finetune_max_epochs": args.finetune_max_epochs}
        result[space] = fit_per_iteration(spec, args.steps, space, overrides)
        accuracies = [record["finetune_accuracy"] for record in result[space]]
        print(f"{space:11s} finetune accuracy per iteration {accuracies} ({time.time() - start:.0f} s)", flush=True)
    out = args.out or RESULTS / f"finetune_fit_{args.task}_{args.algo}_seed{args.seed}.json"
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"results: {out}")


if __name__ == "__main__":
    main()
