"""Labels to target: how many labels each run used before its greedy policy first reached 90% of the labeler's score.

    python -m sb3_icopro.benchmark.labels_to_target benchmarks/results/selection.csv --table --out docs/images

For each run (task, algorithm, labeler, budget, seed) of the benchmark CSVs, the rows are its evaluations in env-step
order; the run reaches the target at its first evaluation whose true return is at least ``--fraction`` (0.9) of the
reference score (for a negative score, as Pendulum's: the score less a tenth of its size), and its labels to target
are the ``labels_used`` of that row. A run that never reaches it is censored: its last ``labels_used`` is a lower
bound, shown with ">=".

The reference score of a (task, labeler) is the mean true return of the CSVs' ``labeler`` rows (the labeler's own
policy: the expert, with 30% random actions for the noisy labeler), or, without such rows, the expert's mean in
``benchmarks/results/expert_scores.json`` (``--reference expert`` always takes the expert's: the ``labeler`` rows of
the expert labeler, else the JSON). Evaluations are every ``eval_every`` env steps, so the count is that of the
first evaluation past the target, not of the exact moment.

The table compares each algorithm with ``--baseline`` (``icopro``: uniform query selection) on the same task, labeler
and budget: the share of labels saved, and the final true return. The figures draw the true return against the
labels used (mean over seeds at each evaluation), one line per algorithm, with the target.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pandas as pd

from sb3_icopro.benchmark.paths import RESULTS
from sb3_icopro.benchmark.plot import PROXY_ONLY, confidence, curves

RUN_KEY = ["task", "algo", "labeler", "budget", "seed"]
GROUP_KEY = ["task", "labeler", "budget"]
LABELER_ALGO = "labeler"
NOT_TRAINED_ON_LABELS = (LABELER_ALGO, *PROXY_ONLY)
EXPERT_SCORES = RESULTS / "expert_scores.json"
#: Benchmark tasks scored under another task's name in expert_scores.json (the same env and true reward).
EXPERT_SCORE_TASKS = {"highway-fast-20k": "highway-fast"}
#: The goal a query selector is judged on: at least this share of labels saved against uniform selection, on at
#: least GOAL_TASKS tasks.
GOAL_SAVING = 0.30
GOAL_TASKS = 2


def load(paths: Sequence[pathlib.Path]) -> pd.DataFrame:
    """The rows of the benchmark CSVs, one frame (a budget of ``None`` reads as -1)."""
    frame = pd.concat([pd.read_csv(path) for path in paths], ignore_index=True)
    frame["budget"] = frame["budget"].fillna(-1).astype(int)
    return frame


def expert_scores(path: pathlib.Path = EXPERT_SCORES) -> dict[str, float]:
    """Task -> the scripted expert's mean true return, from ``expert_scores.json``; empty when there is none."""
    if not path.exists():
        return {}
    tasks = json.loads(path.read_text()).get("tasks", {})
    scores = {task: float(entry["expert"]["mean"]) for task, entry in tasks.items() if "expert" in entry}
    scores.update({task: scores[name] for task, name in EXPERT_SCORE_TASKS.items() if name in scores})
    return scores


def reference_scores(frame: pd.DataFrame, experts: dict[str, float], reference: str = "labeler") -> pd.DataFrame:
    """One row per (task, labeler) of the trained runs: the reference score and where it comes from.

    :param reference: ``"labeler"`` (the labeler's own score) or ``"expert"`` (the expert's, for every labeler)
    """
    labeler_rows = frame[frame["algo"] == LABELER_ALGO]
    rows = []
    for task, labeler in sorted(set(zip(frame["task"], frame["labeler"], strict=True))):
        wanted = labeler if reference == "labeler" else "expert"
        own = labeler_rows[(labeler_rows["task"] == task) & (labeler_rows["labeler"] == wanted)]
        if len(own):
            score, source = float(own["true_return"].mean()), f"{wanted} labeler rows"
        elif task in experts:
            score, source = experts[task], "expert_scores.json"
        else:
            score, source = math.nan, "none"
        rows.append({"task": task, "labeler": labeler, "score": score, "source": source})
    return pd.DataFrame(rows, columns=["task", "labeler", "score", "source"])


def target_of(score: float, fraction: float) -> float:
    """The true return a run must reach: ``fraction`` of ``score``, i.e. ``score`` less ``1 - fraction`` of its size
    (``score - (1 - fraction) * |score|``), which for a negative score (Pendulum's) lies below it, not above."""
    return score - (1.0 - fraction) * abs(score)


def target_share(score: float, fraction: float) -> str:
    """How :func:`target_of` places the target against ``score``, in words: "90% of" or "10% of its size below"."""
    return f"{fraction:.0%} of" if score >= 0 else f"{1 - fraction:.0%} of its size below"


def labels_to_target(frame: pd.DataFrame, scores: pd.DataFrame, fraction: float = 0.9) -> pd.DataFrame:
    """One row per trained run: the target, whether and when (labels, env steps) it was first reached, and the
    final true return and labels used.

    :return: columns ``RUN_KEY`` + ``target, reached, labels_to_target, steps_to_target, labels_bound,
        final_return, final_labels``; ``labels_bound`` is the labels to target, or the final labels of a run that
        never reached it (a lower bound)
    """
    trained = frame[~frame["algo"].isin(NOT_TRAINED_ON_LABELS)]
    targets = {(row.task, row.labeler): target_of(row.score, fraction) for row in scores.itertuples()}
    rows = []
    for key, run in trained.groupby(RUN_KEY, sort=True):
        run = run.sort_values("env_steps")
        target = targets.get((key[0], key[2]), math.nan)
        hits = run[run["true_return"] >= target] if not math.isnan(target) else run.iloc[:0]
        final = run.iloc[-1]
        first = hits.iloc[0] if len(hits) else None
        rows.append(
            {
                **dict(zip(RUN_KEY, key, strict=True)),
                "target": target,
                "reached": first is not None,
                "labels_to_target": float(first["labels_used"]) if first is not None else math.nan,
                "steps_to_target": float(first["env_steps"]) if first is not None else math.nan,
                "labels_bound": float(first["labels_used"] if first is not None else final["labels_used"]),
                "final_return": float(final["true_return"]),
                "final_labels": float(final["labels_used"]),
            }
        )
    columns = [*RUN_KEY, "target", "reached", "labels_to_target", "steps_to_target", "labels_bound"]
    return pd.DataFrame(rows, columns=[*columns, "final_return", "final_labels"])


def summary(runs: pd.DataFrame, baseline: str = "icopro") -> pd.DataFrame:
    """Per (task, labeler, budget, algorithm): runs reaching the target, mean labels to target (a lower bound where
    a run did not reach it), the share saved against ``baseline``, and the final true return against it."""
    rows = []
    for (task, labeler, budget), group in runs.groupby(GROUP_KEY, sort=True):
        base = group[group["algo"] == baseline]
        base_labels = base["labels_bound"].mean() if len(base) else math.nan
        base_return = base["final_return"].mean() if len(base) else math.nan
        base_ci = confidence(base["final_return"].to_numpy()) if len(base) else math.nan
        for algo, algo_runs in group.groupby("algo", sort=True):
            labels = algo_runs["labels_bound"].mean()
            returns = algo_runs["final_return"].to_numpy()
            reached = int(algo_runs["reached"].sum())
            all_reached = reached == len(algo_runs) and len(base) > 0 and bool(base["reached"].all())
            rows.append(
                {
                    "task": task,
                    "labeler": labeler,
                    "budget": budget,
                    "algo": algo,
                    "target": float(algo_runs["target"].iloc[0]),
                    "runs": len(algo_runs),
                    "reached": reached,
                    "labels": labels,
                    "labels_ci": confidence(algo_runs["labels_bound"].to_numpy()),
                    "censored": reached < len(algo_runs),
                    "saving": 1.0 - labels / base_labels if base_labels > 0 else math.nan,
                    "saving_exact": all_reached,
                    "final_return": float(returns.mean()),
                    "final_return_ci": confidence(returns),
                    # Not lower: within the baseline's 95% interval, or above it.
                    "return_not_lower": bool(returns.mean() >= base_return - base_ci) if len(base) else False,
                }
            )
    return pd.DataFrame(rows)


def goal_verdicts(table: pd.DataFrame, baseline: str = "icopro") -> list[str]:
    """Per labeler and algorithm: the tasks on which it needs >= 30% fewer labels than ``baseline`` to reach the
    target (every run of both reaching it) without a lower final return, and whether that is >= 2 tasks."""
    lines = []
    for (labeler, algo), rows in table[table["algo"] != baseline].groupby(["labeler", "algo"], sort=True):
        wins = rows[(rows["saving"] >= GOAL_SAVING) & rows["saving_exact"] & rows["return_not_lower"]]
        tasks = sorted(set(wins["task"]))
        verdict = "meets the goal" if len(tasks) >= GOAL_TASKS else "does not meet the goal"
        lines.append(
            f"- {algo} ({labeler}): {verdict}: >= {GOAL_SAVING:.0%} fewer labels than {baseline} without a lower final "
            f"return on {len(tasks)} of {rows['task'].nunique()} tasks{': ' + ', '.join(tasks) if tasks else ''}"
        )
    return lines


def markdown(table: pd.DataFrame, scores: pd.DataFrame, fraction: float, baseline: str = "icopro") -> str:
    """The table, per task, labeler and budget, and the goal's verdicts."""
    lines = []
    for (task, labeler, budget), rows in table.groupby(GROUP_KEY, sort=True):
        score = scores[(scores["task"] == task) & (scores["labeler"] == labeler)].iloc[0]
        target = target_of(score["score"], fraction)
        share = target_share(score["score"], fraction)
        lines += [
            f"### {task}, {labeler} labeler, budget {budget if budget >= 0 else 'none'}",
            "",
            f"Target: {share} {score['score']:.1f} ({score['source']}) = {target:.1f}.",
            "",
            f"| algorithm | reached | labels to target | labels saved vs {baseline} | final true return | seeds |",
            "|---|---|---|---|---|---|",
        ]
        for row in rows.sort_values("labels").itertuples():
            bound = ">= " if row.censored else ""
            saving = "" if math.isnan(row.saving) or row.algo == baseline else f"{row.saving:+.0%}"
            if saving and not row.saving_exact:
                saving += " (censored)"
            lines.append(
                f"| {row.algo} | {row.reached}/{row.runs} | {bound}{row.labels:.0f} +- {row.labels_ci:.0f} | {saving} | "
                f"{row.final_return:.1f} +- {row.final_return_ci:.1f} | {row.runs} |"
            )
        lines.append("")
    lines += [
        f"Goal: a selector with >= {GOAL_SAVING:.0%} fewer labels than {baseline} on >= {GOAL_TASKS} tasks, without a "
        f"lower final return (mean not below {baseline}'s 95% interval); savings count only where every run of both "
        "reached the target.",
        "",
        *goal_verdicts(table, baseline),
        "",
    ]
    return "\n".join(lines)


def plot(frame: pd.DataFrame, scores: pd.DataFrame, fraction: float, out: pathlib.Path) -> list[pathlib.Path]:
    """Per task, one panel per labeler: true return vs labels used (mean over seeds), one line per algorithm."""
    out.mkdir(parents=True, exist_ok=True)
    trained = frame[~frame["algo"].isin(NOT_TRAINED_ON_LABELS)]
    algos = sorted(trained["algo"].unique())
    colours = {algo: plt.get_cmap("tab10")(index % 10) for index, algo in enumerate(algos)}
    written = []
    for task, task_frame in trained.groupby("task"):
        labelers = sorted(task_frame["labeler"].unique())
        figure, axes = plt.subplots(1, len(labelers), figsize=(6.5 * len(labelers), 4.8), squeeze=False)
        for axis, labeler in zip(axes.flat, labelers, strict=True):
            rows = task_frame[task_frame["labeler"] == labeler]
            for (algo, budget), runs in rows.groupby(["algo", "budget"]):
                summary_rows = curves(runs.assign(variant=algo), "labels_used").sort_values("env_steps")
                label = algo if rows["budget"].nunique() == 1 else f"{algo} (budget {budget})"
                axis.plot(
                    summary_rows["x"], summary_rows["true_return"], color=colours[algo], marker="o", markersize=3, label=label
                )
            score = scores[(scores["task"] == task) & (scores["labeler"] == labeler)]["score"]
            if len(score) and not math.isnan(float(score.iloc[0])):
                score_value = float(score.iloc[0])
                target_label = f"target ({target_share(score_value, fraction)} the labeler's)"
                axis.axhline(target_of(score_value, fraction), color="black", linestyle="--", linewidth=1, label=target_label)
            axis.set_title(f"{labeler} labeler", fontsize=10)
            axis.set_xlabel("labels used")
            axis.set_ylabel("true return")
            axis.grid(alpha=0.3)
            axis.legend(fontsize=7)
        seeds = task_frame["seed"].nunique()
        figure.suptitle(f"{task}: true return vs labels used (mean over {seeds} seeds)")
        figure.tight_layout()
        path = out / f"labels_to_target_{task}.png"
        figure.savefig(path, dpi=110)
        plt.close(figure)
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("csv", type=pathlib.Path, nargs="+", help="benchmark CSVs (their rows are read together)")
    parser.add_argument("--fraction", type=float, default=0.9, help="the target, as a share of the reference score")
    parser.add_argument("--reference", choices=("labeler", "expert"), default="labeler", help="whose score is the target's")
    parser.add_argument("--baseline", default="icopro", help="the algorithm savings are measured against")
    parser.add_argument("--algos", nargs="+", default=None, help="only these algorithms (and the labeler's rows)")
    parser.add_argument("--expert-scores", type=pathlib.Path, default=EXPERT_SCORES)
    parser.add_argument("--table", action="store_true", help="print the markdown table and the goal's verdicts")
    parser.add_argument("--runs", type=pathlib.Path, default=None, help="write the per-run values to this CSV")
    parser.add_argument("--out", type=pathlib.Path, default=None, help="folder for labels_to_target_<task>.png")
    args = parser.parse_args(argv)
    if not 0.0 < args.fraction <= 1.0:
        parser.error(f"--fraction must lie in (0, 1], got {args.fraction}")
    frame = load(args.csv)
    if args.algos is not None:
        frame = frame[frame["algo"].isin([*args.algos, LABELER_ALGO])]
    scores = reference_scores(frame, expert_scores(args.expert_scores), args.reference)
    runs = labels_to_target(frame, scores, args.fraction)
    if args.runs is not None:
        runs.to_csv(args.runs, index=False)
        print(f"wrote {args.runs}")
    if args.out is not None:
        for path in plot(frame, scores, args.fraction, args.out):
            print(f"wrote {path}")
    if args.table:
        print(markdown(summary(runs, args.baseline), scores, args.fraction, args.baseline))


if __name__ == "__main__":
    main()
