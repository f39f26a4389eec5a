"""Simulated labelers that err as people do: Boltzmann-rational, late, biased, skipping and inconsistent.

Each wraps any labeler (scripted, oracle, recorded, web) and composes with the others and with
:mod:`sb3_icopro.labelers.imperfect`'s, e.g. ``LateLabeler(BoltzmannLabeler(OracleLabeler(model), 0.5), delay=2)``.
They are seeded, and their :attr:`~sb3_icopro.labelers.LabelerWrapper.name` carries their parameters, so the label
store records which chain answered. "All good" and skipped answers pass through each of them unchanged unless said
otherwise; a wrapper that takes every correction out of an answer turns it into ``Correction(skipped=True)``, never
into "all good" (which would label the whole segment with the agent's actions).

The preference-learning literature models its simulated teachers in the same spirit (BPref's rational, myopic,
skip, mistake and equal teachers); these are the corrective-action counterparts.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Sequence

import numpy as np
from gymnasium import spaces

from sb3_icopro.labelers.imperfect import LabelerWrapper, query_n_actions
from sb3_icopro.labels.types import Action, Correction, Labeler, Query, is_continuous

logger = logging.getLogger(__name__)


def value_gaps(values: np.ndarray) -> np.ndarray:
    """(T,) how far each state's best action's value lies above the second best's (``inf`` with one action): small
    where the labeler cannot tell the best action from another.

    :param values: (T, n_actions) action values
    """
    values = np.asarray(values, dtype=np.float64)
    if values.shape[1] < 2:
        return np.full(len(values), np.inf)
    ordered = np.sort(values, axis=1)
    return ordered[:, -1] - ordered[:, -2]


def _copy(action: Action) -> Action:
    return action.copy() if isinstance(action, np.ndarray) else action


def _number(name: str, value: object) -> float:
    """``value`` as a float; a clear error for anything but a real number (a quoted YAML value, ``None``, a bool)."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{name} must be a number, got {value!r}")
    return float(value)


def _check_prob(name: str, value: float) -> None:
    if not 0.0 <= _number(name, value) <= 1.0:
        raise ValueError(f"{name} must lie in [0, 1], got {value}")


def _check_min_gap(min_gap: float | None) -> None:
    if min_gap is not None and not (np.isfinite(_number("min_gap", min_gap)) and min_gap > 0):
        raise ValueError(f"min_gap must be a finite value gap > 0 (in the units of the action values), got {min_gap}")


def _check_box(action_space: spaces.Space | None, why: str) -> None:
    if action_space is not None and not (isinstance(action_space, spaces.Box) and action_space.is_bounded()):
        raise ValueError(f"action_space must be a bounded Box ({why}), got {action_space}")


class BoltzmannLabeler(LabelerWrapper):
    """Draws each corrective action of ``base`` afresh from a softmax over its action values: a Boltzmann-rational
    labeler, which errs most where actions are nearly equal.

    Discrete actions: the corrective action at state ``s`` is ``a`` with probability
    ``exp(Q(s, a) / temperature) / sum_b exp(Q(s, b) / temperature)``, over every action (the agent's own included:
    such a label says the agent was right), with ``Q`` the values of the labeler underneath
    (:meth:`~sb3_icopro.labelers.LabelerWrapper.action_values`); ``temperature`` is in the units of those values.
    ``base`` still chooses which states to correct. ``temperature=0`` leaves ``base``'s answers as they are.

    Box actions (``action_space`` given): the values of an action vector are not known, so the same idea is noise
    that grows with the temperature: each element of a corrective action gets Gaussian noise of standard deviation
    ``temperature`` times half the width of its bounds, and is clipped to them.

    :param base: the labeler whose corrections are redrawn; for discrete actions it must have action values
    :param temperature: >= 0; larger is noisier
    :param action_space: a bounded ``Box`` for action vectors; ``None`` for discrete actions
    :param seed: seed of the draws
    :raises ValueError: for a negative temperature, or (discrete actions) a ``base`` without action values
    """

    def __init__(
        self, base: Labeler, temperature: float, action_space: spaces.Box | None = None, seed: int | None = None
    ) -> None:
        super().__init__(base)
        if not (np.isfinite(_number("temperature", temperature)) and temperature >= 0):
            raise ValueError(f"temperature must be a finite number >= 0, got {temperature}")
        _check_box(action_space, "to scale the noise of action vectors")
        if action_space is None:
            self.require_action_values("the softmax is over them; for a Box action space pass action_space=...")
        self.temperature = float(temperature)
        self.action_space = action_space
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.n_changed = 0
        """Corrective actions that differ from ``base``'s."""

    def parameters(self) -> dict[str, object]:
        return {"temperature": self.temperature, "seed": self.seed}

    def label(self, queries: Sequence[Query]) -> list[Correction]:
        corrections = self.ask_base(queries)
        return [self._redraw(query, correction) for query, correction in zip(queries, corrections, strict=True)]

    def _redraw(self, query: Query, correction: Correction) -> Correction:
        if correction.skipped or correction.all_good or self.temperature == 0:
            return correction
        if is_continuous(query) != (self.action_space is not None):
            raise ValueError(
                f"{self.name}: the query's actions are {'vectors' if is_continuous(query) else 'discrete'}; pass "
                "action_space=... exactly for a Box action space"
            )
        actions: dict[int, Action] = {}
        if self.action_space is not None:
            low, high = self.action_space.low.astype(np.float64), self.action_space.high.astype(np.float64)
            for step, action in correction.actions.items():
                noisy = np.asarray(action, dtype=np.float64) + self.rng.normal(0.0, self.temperature * (high - low) / 2)
                actions[step] = np.clip(noisy, low, high).astype(self.action_space.dtype)
            self.n_changed += len(actions)
            return Correction(actions)
        values = self.action_values(query)
        for step, action in correction.actions.items():
            logits = values[step] / self.temperature
            weights = np.exp(logits - logits.max())
            actions[step] = int(self.rng.choice(len(weights), p=weights / weights.sum()))
            self.n_changed += actions[step] != action
        return Correction(actions)


class LateLabeler(LabelerWrapper):
    """Reacts late: the corrective action meant for the state at step ``t`` lands on the state at step ``t + k``.

    A person watching a segment sees the bad action at ``t`` and reacts ``k`` steps later, so their label is
    attached to the state on screen then, with the action they meant for ``t``. A correction whose shifted step
    ``t + k`` falls past the segment's end is dropped (the segment ended before the person reacted); nothing is
    dropped at the segment's start, whose first ``k`` states can only be labeled by "all good". Where two corrections
    land on the same step, the one meant for the later state is kept (the person's latest reaction) and the other is
    dropped. An answer left without corrections becomes ``Correction(skipped=True)``, not "all good". Dropped
    corrections are counted (:attr:`n_dropped`, :attr:`n_emptied`) and logged (``sb3_icopro.labelers.human``,
    INFO). "All good" and skipped answers pass through.

    :param base: the labeler whose corrections are delayed
    :param delay: ``k``, in steps: a fixed ``int`` >= 0, or ``[low, high]``, each correction's ``k`` drawn uniformly
        from ``low..high`` (both included)
    :param seed: seed of the drawn delays
    """

    def __init__(self, base: Labeler, delay: int | Sequence[int], seed: int | None = None) -> None:
        super().__init__(base)
        bounds = list(delay) if isinstance(delay, Sequence) and not isinstance(delay, str) else [delay]
        if (
            len(bounds) not in (1, 2)
            or any(isinstance(k, bool) or not isinstance(k, int | np.integer) for k in bounds)
            or not 0 <= bounds[0] <= bounds[-1]
        ):
            raise ValueError(f"delay must be an int >= 0 or [low, high] with 0 <= low <= high, got {delay!r}")
        self.delay: int | tuple[int, int] = int(bounds[0]) if len(bounds) == 1 else (int(bounds[0]), int(bounds[1]))
        self.low, self.high = int(bounds[0]), int(bounds[-1])
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.n_shifted = 0
        """Corrections attached to a later step."""
        self.n_dropped = 0
        """Corrections dropped: shifted past the segment's end, or onto a step another correction took."""
        self.n_emptied = 0
        """Answers whose every correction was dropped (returned as skipped)."""

    def parameters(self) -> dict[str, object]:
        return {"delay": self.delay, "seed": self.seed if self.low != self.high else None}

    def label(self, queries: Sequence[Query]) -> list[Correction]:
        corrections = self.ask_base(queries)
        dropped = self.n_dropped
        answers = [self._shift(query, correction) for query, correction in zip(queries, corrections, strict=True)]
        if self.n_dropped > dropped:
            logger.info(
                "%s: dropped %d corrections that landed past their segment's end or on a taken step (%d in all)",
                self.name,
                self.n_dropped - dropped,
                self.n_dropped,
            )
        return answers

    def _shift(self, query: Query, correction: Correction) -> Correction:
        if correction.skipped or correction.all_good:
            return correction
        shifted: dict[int, Action] = {}
        for step in sorted(correction.actions):
            delay = self.low if self.low == self.high else int(self.rng.integers(self.low, self.high + 1))
            target = int(step) + delay
            if target >= len(query):
                self.n_dropped += 1
                continue
            self.n_dropped += target in shifted  # the later state's correction replaces it
            shifted[target] = correction.actions[step]
            self.n_shifted += delay > 0
        if not shifted:
            self.n_emptied += 1
            return Correction(skipped=True)
        return Correction(shifted)


class BiasedLabeler(LabelerWrapper):
    """Answers a fixed ``preferred_action`` (brake, IDLE, NOOP) where it is unsure, and ``base``'s answer elsewhere.

    A corrected state counts as unsure when the value gap between its two best actions
    (:func:`value_gaps` of ``base``'s action values) is below ``min_gap``, or else with probability ``unsure_prob``.
    Only the states ``base`` corrects are changed: "all good" and skipped answers pass through.

    :param base: the labeler whose corrections are biased; with ``min_gap``, it must have action values
    :param preferred_action: the action given when unsure: an action index, or an action vector for a Box action
        space
    :param min_gap: value gap (in the units of the action values) below which the labeler is unsure; discrete
        actions only. ``None``: unsure by chance alone
    :param unsure_prob: probability of being unsure at a state whose gap does not already make it so, in [0, 1]
    :param seed: seed of the draws
    :raises ValueError: when neither ``min_gap`` nor ``unsure_prob`` can make it unsure, or for ``min_gap`` without
        action values
    """

    def __init__(
        self,
        base: Labeler,
        preferred_action: int | Sequence[float] | np.ndarray,
        min_gap: float | None = None,
        unsure_prob: float = 0.0,
        seed: int | None = None,
    ) -> None:
        super().__init__(base)
        if isinstance(preferred_action, bool):
            raise ValueError(f"preferred_action must be an action index or an action vector, got {preferred_action!r}")
        if isinstance(preferred_action, int | np.integer):
            if preferred_action < 0:
                raise ValueError(f"preferred_action must be an action index >= 0, got {preferred_action}")
            self.preferred_action: int | np.ndarray = int(preferred_action)
        else:
            vector = np.asarray(preferred_action)
            if vector.ndim == 0 or vector.dtype.kind not in "fiu" or not np.all(np.isfinite(vector)):
                raise ValueError(f"preferred_action must be an action index or a vector of numbers, got {preferred_action!r}")
            self.preferred_action = vector.astype(np.float64)
        _check_min_gap(min_gap)
        _check_prob("unsure_prob", unsure_prob)
        if min_gap is None and unsure_prob == 0:
            raise ValueError("BiasedLabeler is never unsure: give min_gap (a value gap) or unsure_prob > 0")
        if min_gap is not None:
            if isinstance(self.preferred_action, np.ndarray):
                raise ValueError("min_gap compares action values, which exist for discrete actions only; use unsure_prob")
            self.require_action_values("min_gap compares them")
        self.min_gap = min_gap
        self.unsure_prob = float(unsure_prob)
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.n_unsure = 0
        """Corrected states answered with the preferred action."""

    def parameters(self) -> dict[str, object]:
        return {
            "preferred_action": self.preferred_action,
            "min_gap": self.min_gap,
            "unsure_prob": self.unsure_prob,
            "seed": self.seed,
        }

    def label(self, queries: Sequence[Query]) -> list[Correction]:
        corrections = self.ask_base(queries)
        return [self._bias(query, correction) for query, correction in zip(queries, corrections, strict=True)]

    def _bias(self, query: Query, correction: Correction) -> Correction:
        if correction.skipped or correction.all_good:
            return correction
        vector = isinstance(self.preferred_action, np.ndarray)
        if is_continuous(query) != vector:
            raise ValueError(
                f"{self.name}: preferred_action is {'a vector' if vector else 'an index'} but the query's actions are "
                f"{'vectors' if is_continuous(query) else 'indices'}"
            )
        if not vector and query.n_actions is not None and self.preferred_action >= query.n_actions:
            raise ValueError(f"{self.name}: preferred_action {self.preferred_action} is not one of {query.n_actions} actions")
        gaps = value_gaps(self.action_values(query)) if self.min_gap is not None else None
        actions: dict[int, Action] = {}
        for step, action in correction.actions.items():
            unsure = bool(gaps is not None and gaps[step] < self.min_gap)  # type: ignore[operator]
            if not unsure and self.unsure_prob > 0:
                unsure = bool(self.rng.random() < self.unsure_prob)
            self.n_unsure += unsure
            actions[step] = _copy(self.preferred_action) if unsure else action
        return Correction(actions)


class SkippingLabeler(LabelerWrapper):
    """Leaves segments unanswered: each with probability ``skip_prob``, and (with ``min_gap``) every segment where it
    cannot tell the best action in any state (:func:`value_gaps` all below ``min_gap``).

    A skipped segment comes back as ``Correction(skipped=True)``: no label, not "all good"; ``base`` is not shown
    it. With ``skip_prob`` alone it skips as :class:`~sb3_icopro.labelers.PartialLabeler` with
    ``answer_prob = 1 - skip_prob`` does; ``min_gap`` skips the segments a person finds too hard to judge.

    :param base: the labeler that answers the segments not skipped; with ``min_gap``, it must have action values
    :param skip_prob: probability of skipping a segment, in [0, 1]
    :param min_gap: value gap (in the units of the action values) below which a state is too close to call
    :param seed: seed of the draws
    """

    def __init__(self, base: Labeler, skip_prob: float = 0.0, min_gap: float | None = None, seed: int | None = None) -> None:
        super().__init__(base)
        _check_prob("skip_prob", skip_prob)
        _check_min_gap(min_gap)
        if min_gap is None and skip_prob == 0:
            raise ValueError("SkippingLabeler never skips: give skip_prob > 0 or min_gap (a value gap)")
        if min_gap is not None:
            self.require_action_values("min_gap compares them")
        self.skip_prob = float(skip_prob)
        self.min_gap = min_gap
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.n_answered = 0
        self.n_skipped = 0

    def parameters(self) -> dict[str, object]:
        return {"skip_prob": self.skip_prob, "min_gap": self.min_gap, "seed": self.seed}

    def label(self, queries: Sequence[Query]) -> list[Correction]:
        skipped = self.rng.random(len(queries)) < self.skip_prob
        if self.min_gap is not None:
            for index, query in enumerate(queries):
                if not skipped[index]:
                    skipped[index] = value_gaps(self.action_values(query)).max() < self.min_gap
        corrections = self.ask_some(queries, [not skip for skip in skipped])
        self.n_skipped += int(skipped.sum())
        self.n_answered += len(queries) - int(skipped.sum())
        logger.info("%s: skipped %d of %d queries", self.name, int(skipped.sum()), len(queries))
        return corrections


def state_key(query: Query, step: int) -> bytes:
    """A digest of the observation at ``step`` of ``query``: equal for equal states (dtype, shape and values)."""
    observations = query.observations
    if isinstance(observations, dict):
        parts = [observations[key][step] for key in sorted(observations)]
    else:
        parts = [observations[step]]
    digest = hashlib.blake2b(digest_size=16)
    for part in parts:
        array = np.ascontiguousarray(part)
        digest.update(f"{array.dtype.str}{array.shape}".encode())
        digest.update(array.tobytes())
    return digest.digest()


class InconsistentLabeler(LabelerWrapper):
    """Answers a state it has corrected before afresh each time: each later corrective action at that state differs
    from the first one given there with probability ``change_prob``.

    The first correction of a state is ``base``'s, unchanged, and remembered (states are told apart by their
    observation, :func:`state_key`). At each later correction of the same state a fresh draw keeps the first answer
    (probability ``1 - change_prob``) or gives another action: uniform among the other ``n - 1`` discrete actions,
    or uniform in the ``action_space`` box. So two answers to a state differ with probability ``change_prob`` when
    one is the first, and ``2p(1-p) + p^2 (n-2)/(n-1)`` (``p = change_prob``) when neither is. Unlike
    :class:`~sb3_icopro.labelers.NoisyLabeler`, which replaces any correction at a fixed rate whether or not its state
    was seen, this one never changes a state's first answer: its labels of new states are ``base``'s, and what it adds
    is labels that contradict each other on repeated states. "All good" and skipped answers pass through. The memory
    holds one digest and action per corrected state, for the life of the object.

    :param base: the labeler whose first answers are kept
    :param change_prob: probability that a later answer differs from the first, in [0, 1]
    :param n_actions: size of the discrete action space; ``None`` takes it from each query
    :param action_space: a bounded ``Box`` action space, for action vectors
    :param seed: seed of the draws
    """

    def __init__(
        self,
        base: Labeler,
        change_prob: float,
        n_actions: int | None = None,
        action_space: spaces.Box | None = None,
        seed: int | None = None,
    ) -> None:
        super().__init__(base)
        _check_prob("change_prob", change_prob)
        if n_actions is not None and n_actions < 1:
            raise ValueError(f"n_actions must be >= 1, got {n_actions}")
        _check_box(action_space, "to draw other action vectors from")
        self.change_prob = float(change_prob)
        self.n_actions = n_actions
        self.action_space = action_space
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.first_answers: dict[bytes, Action] = {}
        """State digest -> the first corrective action given there."""
        self.n_repeats = 0
        """Corrections of a state corrected before."""
        self.n_changed = 0
        """Of those, the ones that differ from the first."""

    def parameters(self) -> dict[str, object]:
        return {"change_prob": self.change_prob, "seed": self.seed}

    def label(self, queries: Sequence[Query]) -> list[Correction]:
        corrections = self.ask_base(queries)
        return [self._answer(query, correction) for query, correction in zip(queries, corrections, strict=True)]

    def _answer(self, query: Query, correction: Correction) -> Correction:
        if correction.skipped or correction.all_good:
            return correction
        actions: dict[int, Action] = {}
        for step, action in correction.actions.items():
            key = state_key(query, int(step))
            if key not in self.first_answers:
                self.first_answers[key] = _copy(action)
                actions[step] = action
                continue
            first = self.first_answers[key]
            self.n_repeats += 1
            if self.rng.random() < self.change_prob:
                actions[step] = self._other_than(query, first)
                self.n_changed += not np.array_equal(actions[step], first)
            else:
                actions[step] = _copy(first)
        return Correction(actions)

    def _other_than(self, query: Query, first: Action) -> Action:
        if is_continuous(query):
            box = self.action_space
            if box is None:
                raise ValueError(f"{self.name} needs action_space=... (a bounded Box) to draw other action vectors")
            return self.rng.uniform(box.low.astype(np.float64), box.high.astype(np.float64)).astype(box.dtype)
        n_actions = query_n_actions(query, self.n_actions, type(self).__name__)
        if n_actions < 2:
            return first
        other = int(self.rng.integers(n_actions - 1))
        return other if other < int(first) else other + 1  # type: ignore[call-overload]
