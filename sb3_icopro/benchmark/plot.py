"""Figures and tables from a benchmark CSV.

    python -m sb3_icopro.benchmark.plot benchmarks/results/full.csv --out docs/images      # one PNG per task and axis
    python -m sb3_icopro.benchmark.plot benchmarks/results/full.csv --table                # markdown table on stdout
    python -m sb3_icopro.benchmark.plot benchmarks/results/long.csv --out docs/images --suffix _long
    python -m sb3_icopro.benchmark.plot benchmarks/results/highway20k.csv --out docs/images --diagnostics

Curves are the mean over seeds of the true return, with a 95% confidence band (t-interval over seeds), against
env steps and against labels used. ``--diagnostics`` also draws, from the runs' SB3 logs (``logs/<csv stem>/``),
whether the labels stick: the greedy policy's agreement with the labels after finetune and after propagation, the
margin by which corrections win, how often the labeler disagrees with the agent, and the greedy actions.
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

from sb3_icopro.benchmark.paths import log_folder

PROXY_ONLY = ("dqn", "dqn-attention", "sac")
"""The algorithms that learn from the proxy reward alone (no labeler): named without one."""


def load(path: pathlib.Path) -> pd.DataFrame:
    frame = pd.read_csv(path)
    frame["budget"] = frame["budget"].fillna(-1)
    frame["variant"] = np.where(
        frame["algo"].isin(PROXY_ONLY), frame["algo"], frame["algo"] + " (" + frame["labeler"].astype(str) + ")"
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
                name = algo if algo in PROXY_ONLY else f"{algo} ({labeler})"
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


KEY_PARTS = ("task", "algo", "labeler", "budget", "seed")

# (column, title) of the panels of the diagnostics figure; each is drawn where the logs have it.
DIAGNOSTIC_PANELS = (
    ("diagnostics/finetune_agreement_corrections", "corrections kept: after finetune"),
    ("diagnostics/propagation_agreement_corrections", "corrections kept: after propagation"),
    ("diagnostics/propagation_agreement_all_good", '"all good" labels kept: after propagation'),
    ("diagnostics/propagation_margin_corrections", "margin of corrections after propagation (Q units)"),
    ("diagnostics/labeler_disagreement", "queried states where the labeler disagrees"),
    ("diagnostics/corrected_share", "queried states corrected"),
)


def load_diagnostics(csv_path: pathlib.Path, logs: pathlib.Path | None = None) -> pd.DataFrame:
    """Every iteration's logged values of every run of a benchmark CSV, from ``logs/<csv stem>/<key>/progress.csv``.

    :return: one row per iteration, with the run's key fields; empty when there are no logs
    """
    logs = logs or log_folder(csv_path)
    frames = []
    for progress in sorted(logs.glob("*/progress.csv")):
        parts = progress.parent.name.split("_")
        if len(parts) != len(KEY_PARTS) or progress.stat().st_size == 0:
            continue
        frame = pd.read_csv(progress)
        if "train/iteration" not in frame:
            continue
        frame = frame[frame["train/iteration"].notna()].copy()
        for name, value in zip(KEY_PARTS, parts, strict=True):
            frame[name] = value
        frames.append(frame)
    if not frames:
        return pd.DataFrame(columns=[*KEY_PARTS, "train/iteration"])
    frame = pd.concat(frames, ignore_index=True)
    frame["variant"] = frame["algo"] + " (" + frame["labeler"] + ")"
    return frame


def plot_diagnostics(frame: pd.DataFrame, out: pathlib.Path, suffix: str = "") -> list[pathlib.Path]:
    """Per task: the diagnostics panels (mean over seeds against the iteration), and the greedy-action shares."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for task, task_frame in frame.groupby("task"):
        panels = [(column, title) for column, title in DIAGNOSTIC_PANELS if column in task_frame]
        if not panels:
            continue
        figure, axes = plt.subplots(2, 3, figsize=(15, 7.5), squeeze=False)
        variants = sorted(task_frame["variant"].unique())
        colours = {variant: plt.get_cmap("tab10")(index % 10) for index, variant in enumerate(variants)}
        for axis, (column, title) in zip(axes.flat, panels, strict=False):
            for variant, rows in task_frame.groupby("variant"):
                if rows[column].notna().sum() == 0:
                    continue
                mean = rows.groupby("train/iteration")[column].mean()
                axis.plot(mean.index, mean.to_numpy(), color=colours[variant], label=variant, marker="o", markersize=2)
            axis.set_title(title, fontsize=9)
            axis.set_xlabel("iteration")
            axis.grid(alpha=0.3)
        for axis in list(axes.flat)[len(panels) :]:
            axis.axis("off")
        handles, labels = axes.flat[0].get_legend_handles_labels()
        figure.legend(handles, labels, fontsize=7, loc="center right")
        figure.suptitle(f"{task}: do the labels stick? (mean over seeds)")
        figure.tight_layout(rect=(0, 0, 0.84, 1))
        path = out / f"diagnostics_{task}{suffix}.png"
        figure.savefig(path, dpi=100)
        plt.close(figure)
        written.append(path)

        greedy = [column for column in task_frame.columns if column.startswith("diagnostics/greedy_")]
        labelled = [
            variant for variant in variants if task_frame.loc[task_frame["variant"] == variant, greedy].notna().any().any()
        ]
        if not greedy or not labelled:
            continue
        figure, axes = plt.subplots(1, len(labelled), figsize=(3.2 * len(labelled), 3.4), squeeze=False, sharey=True)
        for axis, variant in zip(axes.flat, labelled, strict=True):
            shares = task_frame[task_frame["variant"] == variant].groupby("train/iteration")[greedy].mean().fillna(0.0)
            names = [column.removeprefix("diagnostics/greedy_") for column in greedy]
            axis.stackplot(shares.index, shares.to_numpy().T, labels=names)
            axis.set_title(variant, fontsize=8)
            axis.set_xlabel("iteration")
            axis.set_ylim(0, 1)
        axes.flat[0].set_ylabel("greedy action share, newest iteration")
        handles, labels = axes.flat[0].get_legend_handles_labels()
        figure.legend(handles, labels, fontsize=7, loc="upper right")
        figure.tight_layout(rect=(0, 0, 0.9, 1))
        path = out / f"greedy_actions_{task}{suffix}.png"
        figure.savefig(path, dpi=100)
        plt.close(figure)
        written.append(path)
    return written


def diagnostics_table(frame: pd.DataFrame) -> str:
    """Markdown: per variant, each diagnostic's last logged value (mean over seeds).

    Query diagnostics stop with the queries (once the label budget is spent), so each value is the run's last one.
    """
    columns = [column for column, _ in DIAGNOSTIC_PANELS if column in frame]
    if not columns:
        return ""
    short = [column.removeprefix("diagnostics/") for column in columns]
    lines = ["| task | variant | iterations | " + " | ".join(short) + " |", "|---" * (3 + len(columns)) + "|"]
    for (task, variant), rows in sorted(frame.groupby(["task", "variant"])):
        runs = [run.sort_values("train/iteration") for _, run in rows.groupby("seed")]
        cells = []
        for column in columns:
            last = [run[column].dropna().iloc[-1] for run in runs if run[column].notna().any()]
            cells.append(f"{np.mean(last):.2f}" if last else "")
        iterations = np.mean([run["train/iteration"].max() for run in runs])
        lines.append(f"| {task} | {variant} | {iterations:.0f} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("csv", type=pathlib.Path)
    parser.add_argument("--out", type=pathlib.Path, default=None, help="folder for the PNG figures")
    parser.add_argument("--table", action="store_true", help="print a markdown table")
    parser.add_argument("--suffix", default="", help="added to the figure names: benchmark_<task><suffix>.png")
    parser.add_argument(
        "--diagnostics", action="store_true", help="also draw (with --out) and tabulate (with --table) the diagnostics"
    )
    args = parser.parse_args(argv)
    frame = load(args.csv)
    if args.out is not None:
        for path in plot(frame, args.out, args.suffix):
            print(f"wrote {path}")
    diagnostics = load_diagnostics(args.csv) if args.diagnostics else None
    if args.out is not None and diagnostics is not None:
        for path in plot_diagnostics(diagnostics, args.out, args.suffix):
            print(f"wrote {path}")
    if args.table:
        print(table(frame))
        if diagnostics is not None:
            print(diagnostics_table(diagnostics))


if __name__ == "__main__":
    main()
