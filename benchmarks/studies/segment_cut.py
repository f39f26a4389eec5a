"""How many labels does ICoPro get on a task whose early episodes are shorter than a segment, with each segment cut?

    .venv/bin/python benchmarks/studies/segment_cut.py                       # MinAtar Breakout, 5,000 steps
    .venv/bin/python benchmarks/studies/segment_cut.py --game freeway --steps 3000

ICoPro (``MlpPolicy`` on the flattened grid, as a new user would start) with the game's scripted expert as
labeler, 20-step segments, 10 queries per 1,000-step iteration; once per ``segment_cut``, same seed. Records, per
cut: the queries the labeler answered, the labels they gave, the corrections among them, the shortest and
longest segment asked, and the mean length of the last 100 training episodes. Short finetune
(``--finetune-epochs``) keeps it to a minute or two on a CPU; the question is what can be asked, not how well it learns. Writes
``benchmarks/studies/results/segment_cut_<game>.json``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
from collections.abc import Sequence
from typing import Any

import numpy as np

from sb3_icopro import ICoPro, OracleLabeler
from sb3_icopro.common.segments import SEGMENT_CUTS
from sb3_icopro.envs.minatar import make_minatar_env
from sb3_icopro.experts import MINATAR_EXPERTS
from sb3_icopro.labelers import Correction, Labeler, Query

RESULTS = pathlib.Path(__file__).resolve().parent / "results"


class CountingLabeler(Labeler):
    """Passes queries to ``base`` and counts them and their lengths."""

    def __init__(self, base: Labeler) -> None:
        self.base = base
        self.lengths: list[int] = []

    def label(self, queries: Sequence[Query]) -> list[Correction]:
        self.lengths += [len(query) for query in queries]
        return self.base.label(queries)


def run(game: str, cut: str, steps: int, finetune_epochs: int, seed: int) -> dict[str, Any]:
    labeler = CountingLabeler(OracleLabeler(MINATAR_EXPERTS[game](), corrections_per_segment=1))
    model = ICoPro(
        "MlpPolicy",
        make_minatar_env(game),
        labeler=labeler,
        steps_per_iteration=1000,
        segment_length=20,
        segment_cut=cut,  # type: ignore[arg-type]
        queries_per_iteration=10,
        finetune_max_epochs=finetune_epochs,
        buffer_size=steps,
        seed=seed,
    )
    model.learn(steps)
    lengths = [int(info["l"]) for info in model.ep_info_buffer or []]  # the last 100 episodes
    return {
        "queries": len(labeler.lengths),
        "labels": len(model.labeled_buffer),
        "corrections": int(model.labeled_buffer.n_corrections),
        "segment_lengths": [min(labeler.lengths, default=0), max(labeler.lengths, default=0)],
        "mean_episode_length": round(float(np.mean(lengths)), 2) if lengths else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--game", default="breakout", choices=sorted(MINATAR_EXPERTS))
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--finetune-epochs", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    report: dict[str, Any] = {"game": args.game, "steps": args.steps, "seed": args.seed, "cuts": {}}
    for cut in SEGMENT_CUTS:
        report["cuts"][cut] = run(args.game, cut, args.steps, args.finetune_epochs, args.seed)
        print(cut, report["cuts"][cut], flush=True)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"segment_cut_{args.game}.json").write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
