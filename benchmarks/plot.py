"""Figures and tables from a benchmark CSV.

    python benchmarks/plot.py benchmarks/results/full.csv --out docs/images      # one PNG per task and axis
    python benchmarks/plot.py benchmarks/results/full.csv --table                # markdown table on stdout
    python benchmarks/plot.py benchmarks/results/long.csv --out docs/images --suffix _long

Curves are the mean over seeds of the true return, with a 95% confidence band (t-interval over seeds), against
env steps and against labels used.
"""

from __future__ import annotations

import argparse
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from scipy import stats


def load(path: pathlib.Path) -> pd.DataFrame:
    frame = pd.read_csv(path)
    frame["budget"] = frame["budget"].fillna(-1)
    frame["variant"] = np.where(
        frame["algo"].isin(["dqn"]), frame["algo"], frame["algo"] + " (" + frame["labeler"].astype(str) + ")"
    )
    return frame


def confidence(values: np.ndarray) -> float:
    """Half-width of the 95% t-interval of the mean (0 for a single seed)."""
    if len(values) < 2:
        return 0.0
    return float(stats.t.ppf(0.975, len(values) - 1) * values.std(ddof=1) / np.sqrt(len(values)))


def curves(frame: pd.DataFrame, x: str) -> pd.DataFrame:
    grouped = frame.groupby(["variant", "env_steps"])
    summary = grouped.agg(true_return=("true_return", "mean"), x=(x, "mean"), seeds=("seed", "nunique")).reset_index()
    summary["ci"] = grouped["true_return"].apply(lambda v: confidence(v.to_numpy())).to_numpy()
    return summary


def plot(frame: pd.DataFrame, out: pathlib.Path, suffix: str = "") -> list[pathlib.Path]:
    """One PNG per task: colour by algorithm, solid for the expert labeler, dotted for the noisy one."""
    out.mkdir(parents=True, exist_ok=True)
    algos = sorted(frame["algo"].unique())
    colours = {algo: plt.get_cmap("tab10")(index % 10) for index, algo in enumerate(algos)}
    styles = {
        labeler: style for labeler, style in zip(sorted(frame["labeler"].unique()), ["-", ":", "--", "-."], strict=False)
    }
    written = []
    for task, task_frame in frame.groupby("task"):
        figure, axes = plt.subplots(1, 2, figsize=(13, 4.8))
        for axis, x, label in zip(axes, ["env_steps", "labels_used"], ["env steps", "labels used"], strict=True):
            for (algo, labeler), rows in task_frame.groupby(["algo", "labeler"]):
                summary = curves(rows, x).sort_values("x")
                name = algo if algo == "dqn" else f"{algo} ({labeler})"
                if algo == "labeler":  # not trained: its score is a level to reach
                    axis.axhline(summary["true_return"].mean(), linestyle=styles[labeler], color="black", label=name)
                    continue
                axis.plot(
                    summary["x"],
                    summary["true_return"],
                    styles[labeler],
                    color=colours[algo],
                    marker="o",
                    markersize=3,
                    label=name,
                )
                axis.fill_between(
                    summary["x"],
                    summary["true_return"] - summary["ci"],
                    summary["true_return"] + summary["ci"],
                    color=colours[algo],
                    alpha=0.08,
                )
            axis.set_xlabel(label)
            axis.set_ylabel("true return")
            axis.grid(alpha=0.3)
        seeds = task_frame["seed"].nunique()
        figure.suptitle(f"{task}: true return of the greedy policy (mean over {seeds} seeds, 95% CI)")
        handles, labels = axes[0].get_legend_handles_labels()
        figure.legend(handles, labels, fontsize=7, loc="center right")
        figure.tight_layout(rect=(0, 0, 0.84, 1))
        path = out / f"benchmark_{task}{suffix}.png"
        figure.savefig(path, dpi=110)
        plt.close(figure)
        written.append(path)
    return written


def table(frame: pd.DataFrame) -> str:
    """Markdown: each variant's true return at the last evaluation (mean +- CI over seeds) and its labels."""
    lines = []
    for task, task_frame in frame.groupby("task"):
        last = task_frame[task_frame["env_steps"] == task_frame.groupby(["variant", "seed"])["env_steps"].transform("max")]
        lines += [
            f"### {task}",
            "",
            "| algorithm (labeler) | env steps | true return | proxy return | labels used | corrections | wall s | peak MB "
            "| seeds |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for variant, rows in sorted(last.groupby("variant"), key=lambda item: -item[1]["true_return"].mean()):
            values = rows["true_return"].to_numpy()
            lines.append(
                f"| {variant} | {int(rows['env_steps'].mean())} | {values.mean():.1f} +- {confidence(values):.1f} | "
                f"{rows['proxy_return'].mean():.1f} | {rows['labels_used'].mean():.0f} | {rows['corrections'].mean():.0f} | "
                f"{rows['wall_seconds'].mean():.0f} | {rows['peak_memory_mb'].max():.0f} | {len(rows)} |"
            )
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("csv", type=pathlib.Path)
    parser.add_argument("--out", type=pathlib.Path, default=None, help="folder for the PNG figures")
    parser.add_argument("--table", action="store_true", help="print a markdown table")
    parser.add_argument("--suffix", default="", help="added to the figure names: benchmark_<task><suffix>.png")
    args = parser.parse_args(argv)
    frame = load(args.csv)
    if args.out is not None:
        for path in plot(frame, args.out, args.suffix):
            print(f"wrote {path}")
    if args.table:
        print(table(frame))


if __name__ == "__main__":
    main()
