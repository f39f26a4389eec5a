"""The finetune phase's cost per iteration against the labels held, per schedule, from runs' SB3 CSV logs.

    L=benchmarks/results/logs/finetune_cartpole
    python benchmarks/studies/finetune_cost.py \\
        --run cartpole-zero reference $L/cartpole-zero_icopro-ft-reference_expert_500_0 \\
        --run cartpole-zero incremental $L/cartpole-zero_icopro_expert_500_0 \\
        --out docs/images/finetune_cost.png --table benchmarks/studies/results/finetune_cost.csv

Each ``--run TASK SCHEDULE FOLDER`` names a run's log folder (its ``progress.csv``). Per iteration it reads the labels
held (``labels/total``), the finetune updates (the step of ``train/finetune_n_updates``, which every version of the
package logs) and, where logged, the finetune phase's seconds (``train/finetune_seconds``). The figure has one panel per
task: updates per iteration against the labels held, a line per schedule; the table gives each run's totals.
"""

from __future__ import annotations

import argparse
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pandas as pd


def per_iteration(folder: pathlib.Path) -> pd.DataFrame:
    """One row per ICoPro iteration of the run logged in ``folder``: ``labels``, ``finetune_updates``,
    ``finetune_seconds`` (NaN where the run did not log it) and ``propagation_updates``."""
    log = pd.read_csv(folder / "progress.csv")
    rows = log.dropna(subset=["train/iteration"]).copy()
    cumulative = rows["train/finetune_n_updates"].ffill().fillna(0)
    frame = pd.DataFrame(
        {
            "iteration": rows["train/iteration"].astype(int),
            "labels": rows["labels/total"].ffill().fillna(0).astype(int),
            "finetune_updates": cumulative.diff().fillna(cumulative.iloc[0]).astype(int),
            "finetune_seconds": rows.get("train/finetune_seconds", pd.Series(float("nan"), index=rows.index)).fillna(0.0),
            "propagation_updates": rows["train/n_updates"].diff().fillna(rows["train/n_updates"].iloc[0]).astype(int),
        }
    )
    if "train/finetune_seconds" not in rows:
        frame["finetune_seconds"] = float("nan")
    return frame.reset_index(drop=True)


def summary(runs: list[tuple[str, str, pathlib.Path]]) -> pd.DataFrame:
    """Each run's totals: finetune and propagation updates, the finetune share of gradient steps, seconds."""
    rows = []
    for task, schedule, folder in runs:
        frame = per_iteration(folder)
        finetune, propagation = int(frame.finetune_updates.sum()), int(frame.propagation_updates.sum())
        rows.append(
            {
                "task": task,
                "schedule": schedule,
                "run": folder.name,
                "iterations": len(frame),
                "labels": int(frame.labels.iloc[-1]),
                "finetune_updates": finetune,
                "propagation_updates": propagation,
                "finetune_share": round(finetune / max(finetune + propagation, 1), 3),
                # NaN where the run's version did not log it
                "finetune_seconds": round(float(frame.finetune_seconds.sum(min_count=1)), 1),
                "most_updates_in_an_iteration": int(frame.finetune_updates.max()),
            }
        )
    return pd.DataFrame(rows)


def plot(runs: list[tuple[str, str, pathlib.Path]], out: pathlib.Path) -> None:
    """Finetune updates per iteration against the labels held: a panel per task, a line per run."""
    tasks = list(dict.fromkeys(task for task, _, _ in runs))
    figure, axes = plt.subplots(1, len(tasks), figsize=(4.2 * len(tasks), 3.4), squeeze=False)
    colours = {"reference": "tab:red", "incremental": "tab:blue"}
    for axis, task in zip(axes[0], tasks, strict=True):
        for run_task, schedule, folder in runs:
            if run_task != task:
                continue
            frame = per_iteration(folder)
            axis.plot(frame.labels, frame.finetune_updates, marker=".", alpha=0.8, color=colours.get(schedule), label=schedule)
        axis.set_title(task)
        axis.set_xlabel("labels held")
        axis.set_yscale("symlog", linthresh=10)
        handles, names = axis.get_legend_handles_labels()
        unique = dict(zip(names, handles, strict=True))
        axis.legend(unique.values(), unique.keys(), fontsize=8)
    axes[0][0].set_ylabel("finetune updates in the iteration")
    figure.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=110)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", nargs=3, action="append", required=True, metavar=("TASK", "SCHEDULE", "FOLDER"))
    parser.add_argument("--out", type=pathlib.Path, required=True, help="the figure (PNG)")
    parser.add_argument("--table", type=pathlib.Path, default=None, help="a CSV of each run's totals")
    args = parser.parse_args(argv)
    runs = [(task, schedule, pathlib.Path(folder)) for task, schedule, folder in args.run]
    table = summary(runs)
    print(table.to_string(index=False))
    plot(runs, args.out)
    if args.table is not None:
        args.table.parent.mkdir(parents=True, exist_ok=True)
        table.to_csv(args.table, index=False)


if __name__ == "__main__":
    main()
