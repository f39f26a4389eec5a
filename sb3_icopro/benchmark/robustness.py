"""The robustness benchmark's figure and tables: true return against the strength of each imperfection.

    python -m sb3_icopro.benchmark.robustness benchmarks/results/robustness_cartpole.csv --out docs/images --table

It reads matrix CSVs (:mod:`sb3_icopro.benchmark.run`) whose labelers are ``expert`` and the human-error labelers
(:mod:`sb3_icopro.benchmark.human_errors`). Each run counts by its true return at its last evaluation. Per task, one
figure, ``robustness_<task>.png``: a panel per imperfection, the return against its level (0: ``expert``), a line per
algorithm (the mean over seeds) with a band (the 95% t-interval over seeds), and DQN on the proxy reward as a
horizontal floor (its mean and band). The tables: each algorithm's mean +- interval at each level, and the level at
which each algorithm falls below the floor.
"""

from __future__ import annotations

import argparse
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pandas as pd

from sb3_icopro.benchmark.human_errors import FLOOR, IMPERFECTIONS, ROBUSTNESS_ALGOS, level_of
from sb3_icopro.benchmark.plot import confidence


def final_returns(frame: pd.DataFrame) -> pd.DataFrame:
    """One row per run (task, algo, labeler, budget, seed): its true return at its last evaluation."""
    keys = ["task", "algo", "labeler", "budget", "seed"]
    last = frame[frame["env_steps"] == frame.groupby(keys, dropna=False)["env_steps"].transform("max")]
    return last[[*keys, "true_return"]].reset_index(drop=True)


def levels(frame: pd.DataFrame) -> pd.DataFrame:
    """Per task, imperfection, algorithm (the floor's aside) and level: the mean true return over seeds, the
    half-width of its 95% t-interval and the number of seeds; ``expert``'s runs are level 0 of every imperfection
    measured with that algorithm on that task (one level above 0 at least).

    :param frame: a matrix CSV's rows
    :raises ValueError: when a run's labeler is neither ``expert`` nor a human-error labeler, or a task's runs have
        several label budgets (which the levels would pool)
    """
    runs = final_returns(frame)
    budgets = runs.groupby("task")["budget"].nunique(dropna=False)
    if (budgets > 1).any():
        raise ValueError(f"Tasks {sorted(budgets[budgets > 1].index)} have runs of several label budgets: keep one")
    runs = runs[runs["algo"] != FLOOR]
    unknown = sorted(
        {labeler for labeler in runs["labeler"] if all(level_of(labeler, name) is None for name in IMPERFECTIONS)}
    )
    if unknown:
        raise ValueError(f"Labelers {unknown} are neither 'expert' nor a human-error labeler: not a robustness CSV")
    rows = []
    for name in IMPERFECTIONS:
        level = runs["labeler"].map(lambda labeler, name=name: level_of(labeler, name))
        chosen = runs[level.notna()].assign(imperfection=name, level=level[level.notna()].astype(float))
        # Not an algorithm of which only the expert's runs are there: this imperfection was not measured with it.
        measured = set(map(tuple, chosen.loc[chosen["level"] > 0, ["task", "algo"]].to_numpy()))
        chosen = chosen[[(task, algo) in measured for task, algo in zip(chosen["task"], chosen["algo"], strict=True)]]
        for (task, algo, value), group in chosen.groupby(["task", "algo", "level"]):
            returns = group["true_return"].to_numpy(dtype=float)
            rows.append(
                dict(
                    task=task,
                    imperfection=name,
                    algo=algo,
                    level=value,
                    mean=returns.mean(),
                    ci=confidence(returns),
                    seeds=len(returns),
                )
            )
    return pd.DataFrame(rows, columns=["task", "imperfection", "algo", "level", "mean", "ci", "seeds"])


def floors(frame: pd.DataFrame) -> dict[str, tuple[float, float]]:
    """Per task, DQN on the proxy reward's (:data:`~sb3_icopro.benchmark.human_errors.FLOOR`) mean true return and
    the half-width of its 95% t-interval over seeds."""
    runs = final_returns(frame)
    runs = runs[runs["algo"] == FLOOR]
    return {
        task: (float(group.mean()), confidence(group.to_numpy(dtype=float)))
        for task, group in runs.groupby("task")["true_return"]
    }


def falls_below(curve: pd.DataFrame, floor: float) -> str:
    """The lowest level at which ``curve`` (one algorithm's rows of :func:`levels`) has its mean below ``floor``, with
    ``*`` where its whole interval is below too; ``never (to <highest level>)`` when no level is."""
    curve = curve.sort_values("level")
    below = curve[curve["mean"] < floor]
    if below.empty:
        return f"never (to {curve['level'].max():g})"
    first = below.iloc[0]
    return f"{first['level']:g}" + ("*" if first["mean"] + first["ci"] < floor else "")


def ordered(algos: pd.Series) -> list[str]:
    """The algorithms among ``algos``: the robustness benchmark's in their order, then any others by name."""
    present = set(algos)
    return [algo for algo in ROBUSTNESS_ALGOS if algo in present] + sorted(present - set(ROBUSTNESS_ALGOS))


def crossing_table(frame: pd.DataFrame) -> str:
    """Markdown: per task and imperfection, the level at which each algorithm falls below DQN on the proxy reward
    (:func:`falls_below`; the floor's mean is the line)."""
    table, bottoms = levels(frame), floors(frame)
    algos = ordered(table["algo"])
    lines = [
        "| task | imperfection (parameter) | DQN on the proxy | " + " | ".join(algos) + " |",
        "|---" * (3 + len(algos)) + "|",
    ]
    for (task, name), rows in table.groupby(["task", "imperfection"], sort=False):
        if task not in bottoms:
            raise ValueError(f"No {FLOOR!r} runs on task {task!r}: the floor is DQN on the proxy reward; run it too")
        floor, ci = bottoms[task]
        cells = [falls_below(rows[rows["algo"] == algo], floor) if algo in set(rows["algo"]) else "" for algo in algos]
        parameter = IMPERFECTIONS[name].parameter
        lines.append(f"| {task} | {name} ({parameter}) | {floor:.1f} +- {ci:.1f} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def values_table(frame: pd.DataFrame) -> str:
    """Markdown: each algorithm's true return (mean +- 95% interval over seeds) at each level of each imperfection."""
    lines = []
    for (task, name), rows in levels(frame).groupby(["task", "imperfection"], sort=False):
        values = sorted(rows["level"].unique())
        lines += [f"### {task}: {name} ({IMPERFECTIONS[name].parameter})", ""]
        lines += [
            "| algorithm | " + " | ".join(f"{value:g}" for value in values) + " | seeds |",
            "|---" * (len(values) + 2) + "|",
        ]
        for algo, curve in rows.groupby("algo"):
            by_level = curve.set_index("level")
            cells = [
                f"{by_level.loc[value, 'mean']:.1f} +- {by_level.loc[value, 'ci']:.1f}" if value in by_level.index else ""
                for value in values
            ]
            lines.append(f"| {algo} | " + " | ".join(cells) + f" | {curve['seeds'].min()} |")
        lines.append("")
    return "\n".join(lines)


def figure(frame: pd.DataFrame, task: str) -> plt.Figure:
    """The figure of ``task``: a panel per imperfection measured there, return against level, a line per algorithm
    (labelled by its name) with its band, and the floor (labelled ``dqn (proxy)``) with its band."""
    table = levels(frame)
    table = table[table["task"] == task]
    if table.empty:
        raise ValueError(f"No human-error runs of task {task!r} in the results")
    names = list(dict.fromkeys(table["imperfection"]))
    algos = ordered(table["algo"])
    colours = {algo: plt.get_cmap("tab10")(index % 10) for index, algo in enumerate(algos)}
    bottom = floors(frame).get(task)
    fig, axes = plt.subplots(1, len(names), figsize=(3.6 * len(names) + 1.5, 3.8), squeeze=False, sharey=True)
    for axis, name in zip(axes.flat, names, strict=True):
        rows = table[table["imperfection"] == name]
        for algo in algos:
            curve = rows[rows["algo"] == algo].sort_values("level")
            if curve.empty:
                continue
            x, mean, ci = curve["level"].to_numpy(), curve["mean"].to_numpy(), curve["ci"].to_numpy()
            axis.plot(x, mean, "-o", color=colours[algo], markersize=3, label=algo)
            axis.fill_between(x, mean - ci, mean + ci, color=colours[algo], alpha=0.12)
        if bottom is not None:
            axis.axhline(bottom[0], color="black", linestyle="--", label=f"{FLOOR} (proxy)")
            axis.axhspan(bottom[0] - bottom[1], bottom[0] + bottom[1], color="black", alpha=0.06)
        axis.set_xticks(sorted(rows["level"].unique()))
        axis.set_xlabel(f"{name}: {IMPERFECTIONS[name].parameter}")
        axis.grid(alpha=0.3)
    axes.flat[0].set_ylabel("true return (last evaluation)")
    seeds = int(table["seeds"].min())
    fig.suptitle(f"{task}: true return against the labeler's imperfection (mean over {seeds}+ seeds, 95% t-interval)")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7, loc="center right")
    fig.tight_layout(rect=(0, 0, 0.88, 1))
    return fig


def plot(frame: pd.DataFrame, out: pathlib.Path) -> list[pathlib.Path]:
    """Write :func:`figure` of every task with human-error runs as ``out/robustness_<task>.png``."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for task in sorted(levels(frame)["task"].unique()):
        fig = figure(frame, task)
        path = out / f"robustness_{task}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("csv", type=pathlib.Path, nargs="+", help="matrix CSVs (one per task, say)")
    parser.add_argument("--out", type=pathlib.Path, default=None, help="folder for the PNG figures")
    parser.add_argument("--table", action="store_true", help="print the markdown tables")
    args = parser.parse_args(argv)
    frame = pd.concat([pd.read_csv(path) for path in args.csv], ignore_index=True)
    frame["budget"] = frame["budget"].fillna(-1)
    if args.out is not None:
        for path in plot(frame, args.out):
            print(f"wrote {path}")
    if args.table:
        print(crossing_table(frame))
        print(values_table(frame))


if __name__ == "__main__":
    main()
