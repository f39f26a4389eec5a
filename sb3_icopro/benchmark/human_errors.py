"""The robustness benchmark's labelers: the task's own labeler, erring as people do at a few strengths.

Each labeler name, ``<imperfection>-<level>`` (``boltzmann-0.1``, ``late-2``, ``biased-0.5``, ``skip-0.25``), is the
task's entry labeler (:func:`~sb3_icopro.benchmark.tasks.labeler_spec`'s ``expert``) wrapped in one of
:mod:`sb3_icopro.labelers.human`'s wrappers, seeded with the run's seed; level 0 of every imperfection is ``expert``
itself. :data:`IMPERFECTIONS` says, for each, the wrapper, the parameter its level sets, the levels and why, and the
tasks it runs on. ``python -m sb3_icopro.benchmark.robustness`` draws return against level from the matrix's CSV.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym

EXPERT = "expert"
"""Level 0 of every imperfection: the task's labeler as it is."""
ROBUSTNESS_TASKS = ("cartpole-zero", "highway-fast-20k")
"""The tasks of the robustness benchmark (a MinAtar game joins them once one exists)."""
ROBUSTNESS_ALGOS = ("icopro", "labels-only", "pvp", "dqfd", "rlif", "dqn")
"""The algorithms of the robustness benchmark; the last, DQN on the proxy reward (no labels), is its floor."""
FLOOR = "dqn"

# The action a biased labeler falls back on where unsure: highway-env's IDLE (keep lane and speed); CartPole has no
# neutral action, so its bias is to one side (push left).
PREFERRED_ACTION = {"cartpole-zero": 0, "highway-fast-20k": 1}


@dataclass(frozen=True)
class Imperfection:
    """One way of erring, at a few strengths.

    :param wrapper: the :mod:`sb3_icopro.labelers.human` wrapper, by class name
    :param parameter: the wrapper's argument that the level sets
    :param levels: the strengths above level 0 (the expert), in the parameter's units, increasing
    :param tasks: the tasks it runs on (of :data:`ROBUSTNESS_TASKS`)
    :param why_not: why it does not run on the other tasks, for the error that says so
    :param fixed: per task, the wrapper's other arguments
    """

    wrapper: str
    parameter: str
    levels: tuple[float, ...]
    tasks: tuple[str, ...]
    why_not: str = ""
    fixed: dict[str, dict[str, Any]] = field(default_factory=dict)

    def level_names(self, name: str) -> list[str]:
        """The labeler names of the levels above 0, e.g. ``["late-1", "late-2", "late-4"]`` for ``name="late"``."""
        return [f"{name}-{level:g}" for level in self.levels]


IMPERFECTIONS: dict[str, Imperfection] = {
    # Temperatures in the units of HighwayExpert's values, whose gap between the two best actions was below 0.06 in
    # a quarter of highway-fast's states, 0.075 at the median and below 0.24 in nine of ten (docs/labelers.md): at
    # 0.05 the driver errs at close calls, at 0.2 at most states.
    "boltzmann": Imperfection(
        "BoltzmannLabeler",
        "temperature",
        (0.05, 0.1, 0.2),
        ("highway-fast-20k",),
        "it draws from a softmax over the labeler's action values, and CartPoleExpert has none",
    ),
    # Steps late, in segments of 10: highway-fast decides once a second, so 1-2 steps is a person's reaction time
    # there, 4 a distracted one's (CartPole's 50 steps a second make any of them quick); a correction meant for one
    # of the last `delay` steps of a segment is dropped.
    "late": Imperfection("LateLabeler", "delay", (1, 2, 4), ROBUSTNESS_TASKS),
    # The share of corrections where the labeler is unsure and answers its favourite action; by chance, not by value
    # gap, so that it means the same on a task whose expert has no values (CartPole).
    "biased": Imperfection(
        "BiasedLabeler",
        "unsure_prob",
        (0.25, 0.5, 0.75),
        ROBUSTNESS_TASKS,
        fixed={task: {"preferred_action": action} for task, action in PREFERRED_ACTION.items()},
    ),
    # The share of segments left unanswered (by chance: value-free, as above). Skipped segments add no label, so
    # they spend no label budget: a skipping labeler gives the same labels later.
    "skip": Imperfection("SkippingLabeler", "skip_prob", (0.25, 0.5, 0.75), ROBUSTNESS_TASKS),
    # Runs nowhere yet: it changes only labels of a state labelled before, and CartPole's and highway's observations
    # are continuous, so a corrected state never recurs exactly: it would be the expert. For a MinAtar game.
    "inconsistent": Imperfection(
        "InconsistentLabeler",
        "change_prob",
        (0.25, 0.5, 0.75),
        (),
        "it changes only the answers at a state corrected before, and this task's observations are continuous: no "
        "corrected state recurs exactly, so it would label as the expert does",
    ),
}

HUMAN_ERROR_LABELERS: dict[str, tuple[str, float]] = {
    labeler: (name, level)
    for name, imperfection in IMPERFECTIONS.items()
    for labeler, level in zip(imperfection.level_names(name), imperfection.levels, strict=True)
}
"""Labeler name -> (imperfection, level), for every level above 0."""


def level_of(labeler: str, imperfection: str) -> float | None:
    """The level of ``imperfection`` that the labeler called ``labeler`` has: 0 for :data:`EXPERT`, ``None`` for a
    labeler of another imperfection (or none)."""
    if labeler == EXPERT:
        return 0.0
    name, level = HUMAN_ERROR_LABELERS.get(labeler, ("", 0.0))
    return level if name == imperfection else None


def human_error_runs_on(labeler: str, task: str) -> bool:
    """Whether the labeler called ``labeler`` (one of :data:`HUMAN_ERROR_LABELERS`) runs on ``task``."""
    return task in IMPERFECTIONS[HUMAN_ERROR_LABELERS[labeler][0]].tasks


def human_error_spec(
    labeler: str, task: str, base: dict[str, Any], action_space: gym.spaces.Space, seed: int
) -> dict[str, Any]:
    """The spec (:mod:`sb3_icopro.zoo.specs`) of the labeler called ``labeler``: ``base`` (the task's labeler spec)
    in its imperfection's wrapper, at its level, seeded with ``seed``.

    :raises ValueError: for a name that is not one of :data:`HUMAN_ERROR_LABELERS`, a task it does not run on (saying
        why), or an action space other than Discrete
    """
    if labeler not in HUMAN_ERROR_LABELERS:
        raise ValueError(f"Unknown labeler {labeler!r}: the human-error labelers are {sorted(HUMAN_ERROR_LABELERS)}")
    name, level = HUMAN_ERROR_LABELERS[labeler]
    imperfection = IMPERFECTIONS[name]
    if task not in imperfection.tasks:
        where = f"it runs on {list(imperfection.tasks)} only" if imperfection.tasks else "it runs on no task yet"
        raise ValueError(f"No {labeler!r} labeler on task {task!r}: {where}; {imperfection.why_not or 'not chosen'}")
    if not isinstance(action_space, gym.spaces.Discrete):
        raise ValueError(f"The {labeler!r} labeler is for discrete actions; task {task!r} has {action_space}")
    value: int | float = int(level) if name == "late" else level
    kwargs = {"base": base, imperfection.parameter: value, **imperfection.fixed.get(task, {}), "seed": seed}
    if name == "inconsistent":
        kwargs["n_actions"] = int(action_space.n)
    return {"class": f"sb3_icopro.labelers.{imperfection.wrapper}", "kwargs": kwargs}
