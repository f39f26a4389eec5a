"""Imperfect labelers: wrappers that make any labeler noisy, budgeted, or answer only some queries.

They compose: ``BudgetedLabeler(NoisyLabeler(OracleLabeler(expert), 0.2), max_labels=500)``. Models of how people
err (late, biased, Boltzmann-rational, skipping, inconsistent) are in :mod:`sb3_icopro.labelers.human`.
A query a wrapper does not answer comes back as ``Correction(skipped=True)``, which adds no label (an empty
``Correction`` would mean "all good" and label the whole segment with the agent's actions).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np
from gymnasium import spaces

from sb3_icopro.labels.types import Action, Correction, InvalidCorrectionError, Labeler, Query

logger = logging.getLogger(__name__)


def labels_added_by(query: Query, correction: Correction) -> int:
    """How many labels ``correction`` puts into the labeled buffer: its corrections, the whole segment when
    all good, none when skipped (:meth:`Correction.n_labels` of the query's length)."""
    return correction.n_labels(len(query))


def query_n_actions(query: Query, n_actions: int | None, who: str) -> int:
    """The size of the discrete action space: ``n_actions`` when given, else the query's ``n_actions``, else the
    number of its ``action_names``.

    :raises ValueError: naming ``who`` when none of these says
    """
    if n_actions is not None:
        return n_actions
    if query.n_actions is not None:
        return query.n_actions
    if query.action_names is None:
        raise ValueError(f"{who} needs the number of actions: pass n_actions=..., the environment names no actions")
    return len(query.action_names)


class LabelerWrapper(Labeler):
    """A labeler that changes the answers of another one (``base``).

    Its :attr:`name` is the chain of wrappers with their parameters (:meth:`parameters`), e.g.
    ``NoisyLabeler(random_action_prob=0.2, seed=0, OracleLabeler(DQN))``: what the label store records per answer.
    """

    def __init__(self, base: Labeler) -> None:
        if not isinstance(base, Labeler):
            raise TypeError(f"{type(self).__name__} wraps a Labeler, got {type(base).__name__}")
        self.base = base

    def ask_base(self, queries: Sequence[Query]) -> list[Correction]:
        """``base``'s answers to ``queries``, checked to be one per query."""
        if not queries:
            return []
        corrections = list(self.base.label(queries))
        if len(corrections) != len(queries):
            raise InvalidCorrectionError(f"{self.base.name} returned {len(corrections)} answers to {len(queries)} queries")
        return corrections

    def ask_some(self, queries: Sequence[Query], answered: Sequence[bool]) -> list[Correction]:
        """``base``'s answers to the queries where ``answered`` is true, ``Correction(skipped=True)`` to the others
        (``base`` is not shown them)."""
        chosen = [query for query, answer in zip(queries, answered, strict=True) if answer]
        answers = iter(self.ask_base(chosen))
        return [next(answers) if answer else Correction(skipped=True) for answer in answered]

    @property
    def has_action_values(self) -> bool:
        """Whether the labeler underneath scores every action (see :meth:`action_values`)."""
        return bool(getattr(self.base, "has_action_values", False))

    def action_values(self, query: Query) -> np.ndarray:
        """The value of each action in each state of ``query``, (T, n_actions), of the labeler underneath (an
        :class:`~sb3_icopro.labelers.OracleLabeler` of a model with values), before any wrapper changes its answers."""
        return self.base.action_values(query)  # type: ignore[attr-defined, no-any-return]

    def require_action_values(self, why: str) -> None:
        """Fail now, naming what is missing, when the labeler underneath has no :meth:`action_values`.

        :param why: what the values are for, to say in the error
        """
        if not self.has_action_values:
            raise ValueError(
                f"{type(self).__name__} needs a labeler with action values ({why}): an OracleLabeler of a DQN-family "
                f"model or of a scripted expert that scores actions (such as HighwayExpert); {self.base.name} has none"
            )

    def parameters(self) -> dict[str, object]:
        """The parameters shown in :attr:`name` (subclasses list theirs; ``None`` values are left out)."""
        return {}

    def preferred_actions(self, query: Query) -> np.ndarray | None:
        """``base``'s preferred actions: what the underlying labeler thinks, before this wrapper changes its answers
        (no noise, no budget, no skipping)."""
        return self.base.preferred_actions(query)

    def training_ended(self) -> None:
        self.base.training_ended()

    @property
    def needs_frames(self) -> bool:  # type: ignore[override]
        return self.base.needs_frames

    @property
    def name(self) -> str:
        shown = [f"{key}={_shown(value)}" for key, value in self.parameters().items() if value is not None]
        return f"{type(self).__name__}({', '.join([*shown, self.base.name])})"


def _shown(value: object) -> str:
    """A parameter as :attr:`LabelerWrapper.name` shows it (arrays as lists)."""
    if isinstance(value, np.ndarray):
        return repr(value.tolist())
    return repr(value)


class NoisyLabeler(LabelerWrapper):
    """Replaces each corrective action of ``base`` by a uniformly random action with probability
    ``random_action_prob`` (the paper's ``cf_random``).

    The random action is drawn from all ``n_actions`` actions, so it may by chance be the original one, or the
    agent's own; for a ``Box`` action space (``action_space``), uniformly from the box. "All good" and skipped
    answers are passed through unchanged. :meth:`preferred_actions` are ``base``'s, without noise: what the
    underlying labeler thinks, not what this one answers.

    :param base: the labeler whose answers are perturbed
    :param random_action_prob: probability that a corrective action is replaced, in [0, 1]
    :param n_actions: size of the action space; ``None`` takes it from each query (``n_actions``, else the
        number of ``action_names``)
    :param seed: seed of the noise
    :param action_space: a bounded ``Box`` action space, for corrective action vectors (then ``n_actions`` is
        not used)
    """

    def __init__(
        self,
        base: Labeler,
        random_action_prob: float,
        n_actions: int | None = None,
        seed: int | None = None,
        action_space: spaces.Box | None = None,
    ) -> None:
        super().__init__(base)
        if not 0.0 <= random_action_prob <= 1.0:
            raise ValueError(f"random_action_prob must lie in [0, 1], got {random_action_prob}")
        if n_actions is not None and n_actions < 1:
            raise ValueError(f"n_actions must be >= 1, got {n_actions}")
        if action_space is not None and not (isinstance(action_space, spaces.Box) and action_space.is_bounded()):
            raise ValueError(f"action_space must be a bounded Box to draw random actions from, got {action_space}")
        self.random_action_prob = random_action_prob
        self.n_actions = n_actions
        self.action_space = action_space
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.n_replaced = 0

    def label(self, queries: Sequence[Query]) -> list[Correction]:
        corrections = self.ask_base(queries)
        return [self._perturb(query, correction) for query, correction in zip(queries, corrections, strict=True)]

    def parameters(self) -> dict[str, object]:
        return {"random_action_prob": self.random_action_prob, "seed": self.seed}

    def _perturb(self, query: Query, correction: Correction) -> Correction:
        if correction.skipped or correction.all_good:
            return correction
        n_actions = query_n_actions(query, self.n_actions, type(self).__name__) if self.action_space is None else 0
        actions = {}
        for step, action in correction.actions.items():
            if self.rng.random() < self.random_action_prob:
                action = self._random_action(n_actions)
                self.n_replaced += 1
            actions[step] = action
        return Correction(actions)

    def _random_action(self, n_actions: int) -> Action:
        box = self.action_space
        if box is None:
            return int(self.rng.integers(n_actions))
        return self.rng.uniform(box.low.astype(np.float64), box.high.astype(np.float64)).astype(box.dtype)


class BudgetedLabeler(LabelerWrapper):
    """Answers until ``max_labels`` labels have been given, then answers no more.

    A label is one entry of the labeled buffer: each corrective action counts one, an "all good" answer counts
    the segment's length. Answers are taken in query order while they fit; one that would overshoot is trimmed
    (its corrections beyond the budget dropped) or, when "all good" and too long, skipped. Once the budget is spent
    ``base`` is not asked any more, every query is answered ``Correction(skipped=True)`` and a warning is logged
    once. The budget is never exceeded.

    :param base: the labeler that answers while budget remains
    :param max_labels: the number of labels that may be given, >= 0
    """

    def __init__(self, base: Labeler, max_labels: int) -> None:
        super().__init__(base)
        if max_labels < 0:
            raise ValueError(f"max_labels must be >= 0, got {max_labels}")
        self.max_labels = max_labels
        self.n_labels = 0
        self.n_skipped = 0
        self._announced = False

    def parameters(self) -> dict[str, object]:
        return {"max_labels": self.max_labels}

    @property
    def remaining(self) -> int:
        """Labels that may still be given."""
        return self.max_labels - self.n_labels

    @property
    def spent(self) -> bool:
        return self.remaining <= 0

    def label(self, queries: Sequence[Query]) -> list[Correction]:
        if self.spent:
            self._announce()
            self.n_skipped += len(queries)
            return [Correction(skipped=True) for _ in queries]
        answers = []
        for query, correction in zip(queries, self.ask_base(queries), strict=True):
            correction = self._fit(query, correction)
            self.n_labels += labels_added_by(query, correction)
            self.n_skipped += correction.skipped
            answers.append(correction)
        if self.spent:
            self._announce()
        return answers

    def _fit(self, query: Query, correction: Correction) -> Correction:
        cost = labels_added_by(query, correction)
        if correction.skipped or cost <= self.remaining:
            return correction
        if correction.all_good or self.remaining <= 0:
            return Correction(skipped=True)
        kept = sorted(correction.actions)[: self.remaining]
        return Correction({step: correction.actions[step] for step in kept})

    def _announce(self) -> None:
        if not self._announced:
            logger.warning("%s: the budget of %d labels is spent; answering no more queries", self.name, self.max_labels)
            self._announced = True


class PartialLabeler(LabelerWrapper):
    """Answers each query with probability ``answer_prob`` (a labeler that looks at only some segments).

    ``base`` is asked only about the queries drawn; the others are answered ``Correction(skipped=True)``.

    :param base: the labeler that answers the drawn queries
    :param answer_prob: probability that a query is answered, in [0, 1]
    :param seed: seed of the draws
    """

    def __init__(self, base: Labeler, answer_prob: float, seed: int | None = None) -> None:
        super().__init__(base)
        if not 0.0 <= answer_prob <= 1.0:
            raise ValueError(f"answer_prob must lie in [0, 1], got {answer_prob}")
        self.answer_prob = answer_prob
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.n_answered = 0
        self.n_skipped = 0

    def parameters(self) -> dict[str, object]:
        return {"answer_prob": self.answer_prob, "seed": self.seed}

    def label(self, queries: Sequence[Query]) -> list[Correction]:
        answered = list(self.rng.random(len(queries)) < self.answer_prob)
        corrections = self.ask_some(queries, answered)
        self.n_answered += sum(answered)
        self.n_skipped += len(queries) - sum(answered)
        logger.info("%s: answered %d of %d queries", self.name, sum(answered), len(queries))
        return corrections
