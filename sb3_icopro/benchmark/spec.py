"""The runs of the benchmark matrix: one :class:`RunSpec` per task x algorithm x labeler x label budget x seed."""

from __future__ import annotations

import itertools
import pathlib
from dataclasses import dataclass

from sb3_icopro.benchmark.tasks import LABELER_AS_POLICY, labeler_has_policy, labeler_runs_on
from sb3_icopro.benchmark.variants import ALGORITHMS


@dataclass(frozen=True)
class RunSpec:
    """One cell of the matrix, for one seed."""

    task: str
    algo: str
    labeler: str
    budget: int | None
    seed: int
    mode: str
    log_root: str | None = None

    @property
    def key(self) -> tuple[str, ...]:
        return (self.task, self.algo, self.labeler, str(self.budget), str(self.seed))

    @property
    def log_folder(self) -> pathlib.Path | None:
        """Where the run's SB3 logs (``progress.csv``, with the ``diagnostics/`` keys) go, if anywhere."""
        if self.log_root is None:
            return None
        return pathlib.Path(self.log_root) / "_".join(self.key)


def matrix(
    mode: str,
    tasks: list[str],
    algos: list[str],
    labelers: list[str],
    budgets: list[int | None],
    seeds: list[int],
    log_root: str | None = None,
) -> list[RunSpec]:
    """Every run of the matrix; DQN (no labels) once per task and seed, the labeler's own policy once per labeler
    that has one (:func:`~sb3_icopro.benchmark.tasks.labeler_has_policy`); an algorithm only on the tasks it runs on
    (:meth:`~sb3_icopro.benchmark.tasks.Algo.runs_on`), a labeler only on those it exists on."""
    specs = []
    for task, algo, labeler, budget, seed in itertools.product(tasks, algos, labelers, budgets, seeds):
        if algo != LABELER_AS_POLICY and not ALGORITHMS[algo].runs_on(task):
            continue
        if algo != LABELER_AS_POLICY and not ALGORITHMS[algo].uses_labels and (labeler != labelers[0] or budget != budgets[0]):
            continue
        if algo == LABELER_AS_POLICY and (budget != budgets[0] or not labeler_has_policy(labeler)):
            continue
        if not labeler_runs_on(labeler, task):
            continue
        specs.append(RunSpec(task, algo, labeler, budget, seed, mode, log_root))
    return specs
