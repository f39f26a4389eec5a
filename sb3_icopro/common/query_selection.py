"""Which segments to show the labeler: query selection.

Each iteration, the newest steps are cut into candidate segments (:func:`~sb3_icopro.common.segments.cut_segments`)
and ``queries_per_iteration`` of them are queried. The reference draws them uniformly; a :class:`QuerySelector`
instead scores every candidate from the model and the replay data, and the top-scoring ones are queried (ties broken
at random). A :class:`MixtureSelector` draws a share of the queries uniformly from the rest, so that selection never
starves parts of the state space.

A selector reads the model only through :class:`SelectionModel`, the quantities it needs; each family of corrective
algorithms computes them in its own formula (:class:`~sb3_icopro.common.corrective.dqn.CorrectiveDQN` from its
Q-networks, :class:`~sb3_icopro.common.corrective.actor_critic.CorrectiveActorCritic` from its actor and critics), so a
new family needs no change here. Built-in selectors score each state of a segment and average over its steps
(``reduce="max"`` takes its highest):

- :class:`UncertaintySelector` (``"uncertainty"``): :meth:`SelectionModel.value_spread`, highest where the model is
  least sure of its action;
- :class:`DisagreementSelector` (``"disagreement"``): :meth:`SelectionModel.reference_disagreement`, how far the
  model's action is from its reference network's;
- :class:`TDErrorSelector` (``"td_error"``): :meth:`SelectionModel.td_errors`, the 1-step TD error on the proxy
  reward, from the replay buffer's rewards, next observations and dones;
- :class:`NoveltySelector` (``"novelty"``): the distance, in the model's feature space
  (:meth:`SelectionModel.state_features`), to the nearest labeled state; 0 everywhere while no state is labeled, so
  the first queries are drawn uniformly.
"""

from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar, Literal, Protocol

import numpy as np
import torch as th
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from sb3_icopro.common.batching import BATCH_SIZE, TensorObservations, actor_features, in_batches, q_features
from sb3_icopro.common.labeled_buffer import LabeledBuffer
from sb3_icopro.common.segments import Segment
from sb3_icopro.labels.types import Query

Reduce = Literal["mean", "max"]
REDUCTIONS: tuple[Reduce, ...] = ("mean", "max")
UNIFORM = "uniform"
#: The uniform share of a mixture named ``"<selector>+uniform"``.
DEFAULT_UNIFORM_SHARE = 0.25


class SelectionModel(Protocol):
    """What a query selector needs from a model: its replay and labeled data, and per-state quantities.

    The per-state methods take observations as the networks see them (normalised, on the model's device) and are
    called without gradients, with the networks in evaluation mode.
    """

    @property
    def labeled_buffer(self) -> LabeledBuffer:
        """The labels held."""
        ...

    def replay_observations(self, positions: np.ndarray, env_indices: np.ndarray) -> TensorObservations:
        """The replay buffer's observations at (``positions``, ``env_indices``), as the networks see them."""
        ...

    def replay_transitions(self, positions: np.ndarray, env_indices: np.ndarray) -> ReplayBufferSamples:
        """The replay buffer's 1-step transitions at (``positions``, ``env_indices``), read env by env."""
        ...

    def labeled_observations(self, indices: np.ndarray) -> TensorObservations:
        """The labeled buffer's observations at ``indices``, as the networks see them."""
        ...

    def value_spread(self, observations: TensorObservations) -> np.ndarray:
        """(N,) how unsure the model is of its action in each state: the higher, the less sure."""
        ...

    def reference_disagreement(self, observations: TensorObservations) -> np.ndarray:
        """(N,) how far the model's action is from its reference network's in each state (0 where they agree)."""
        ...

    def td_errors(self, samples: ReplayBufferSamples) -> th.Tensor:
        """(N,) the absolute 1-step TD error of each transition on its stored (proxy) reward."""
        ...

    def state_features(self, observations: TensorObservations) -> th.Tensor:
        """(N, features) what the model's last layer reads in each state."""
        ...


class QuerySelector(ABC):
    """Scores the candidate segments of an iteration; the highest scores are queried.

    Subclasses implement :meth:`score`. Keep a selector a small description of what to score (it is saved with the
    model): read everything else from the model when scoring.
    """

    #: The name logs, the label store and the labeling page show; the class name when ``None``.
    selector_name: ClassVar[str | None] = None

    @property
    def name(self) -> str:
        return self.selector_name or type(self).__name__

    @abstractmethod
    def score(self, model: SelectionModel, segments: Sequence[Segment]) -> np.ndarray:
        """Score each candidate segment; the higher, the sooner it is queried.

        Called between collection and training, with the networks in evaluation mode.

        :param model: the algorithm, read through :class:`SelectionModel`
        :param segments: the candidates, segments of the newest iteration in the replay buffer
        :return: (len(segments),) finite scores, or ``-inf``
        """


@dataclass(frozen=True)
class UniformSelector(QuerySelector):
    """The reference's choice: segments drawn uniformly without replacement; nothing is scored."""

    selector_name: ClassVar[str | None] = UNIFORM

    def score(self, model: SelectionModel, segments: Sequence[Segment]) -> np.ndarray:
        return np.zeros(len(segments))


@dataclass(frozen=True)
class MixtureSelector(QuerySelector):
    """``selector``'s top-scoring segments, and a ``uniform_share`` of the queries drawn uniformly from the rest.

    Of ``n`` queries, ``ceil(uniform_share * n)`` are drawn uniformly (at least one whenever the share is above 0),
    the others are ``selector``'s best.

    :param selector: the selector that scores the segments
    :param uniform_share: the share of each iteration's queries drawn uniformly, in [0, 1]
    """

    selector: QuerySelector
    uniform_share: float = DEFAULT_UNIFORM_SHARE

    def __post_init__(self) -> None:
        if not isinstance(self.selector, QuerySelector):
            raise ValueError(f"MixtureSelector needs a QuerySelector, got {self.selector!r}")
        if isinstance(self.selector, MixtureSelector | UniformSelector):
            raise ValueError(f"MixtureSelector mixes a scoring selector with uniform draws, not a {self.selector.name!r}")
        if not 0.0 <= self.uniform_share <= 1.0:
            raise ValueError(f"uniform_share must lie in [0, 1], got {self.uniform_share}")

    @property
    def name(self) -> str:
        return f"{self.selector.name}+{UNIFORM}"

    def n_uniform(self, n_queries: int) -> int:
        """How many of ``n_queries`` are drawn uniformly."""
        return min(n_queries, math.ceil(round(self.uniform_share * n_queries, 9)))

    def score(self, model: SelectionModel, segments: Sequence[Segment]) -> np.ndarray:
        return self.selector.score(model, segments)


@dataclass(frozen=True)
class StepScoreSelector(QuerySelector):
    """A selector that scores each state of a segment, then reduces over the segment's steps.

    :param reduce: ``"mean"`` (default) over the steps of a segment, or ``"max"``
    """

    reduce: Reduce = "mean"

    def __post_init__(self) -> None:
        if self.reduce not in REDUCTIONS:
            raise ValueError(f"reduce must be one of {REDUCTIONS}, got {self.reduce!r}")

    @abstractmethod
    def step_scores(self, model: SelectionModel, positions: np.ndarray, env_indices: np.ndarray) -> np.ndarray:
        """(N,) a score per step at (``positions``, ``env_indices``) of the replay buffer."""

    def score(self, model: SelectionModel, segments: Sequence[Segment]) -> np.ndarray:
        if not segments:
            return np.zeros(0)
        positions = np.concatenate([segment.positions for segment in segments])
        env_indices = np.concatenate([np.full(len(segment.positions), segment.env_index) for segment in segments])
        steps = np.asarray(self.step_scores(model, positions, env_indices), dtype=np.float64)
        pieces = np.split(steps, np.cumsum([len(segment.positions) for segment in segments])[:-1])
        return np.array([piece.mean() if self.reduce == "mean" else piece.max() for piece in pieces])


@dataclass(frozen=True)
class UncertaintySelector(StepScoreSelector):
    """Segments where the model is least sure of its action (:meth:`SelectionModel.value_spread`)."""

    selector_name: ClassVar[str | None] = "uncertainty"

    def step_scores(self, model: SelectionModel, positions: np.ndarray, env_indices: np.ndarray) -> np.ndarray:
        return model.value_spread(model.replay_observations(positions, env_indices))


@dataclass(frozen=True)
class DisagreementSelector(StepScoreSelector):
    """Segments where the model's action departs most from its reference network's
    (:meth:`SelectionModel.reference_disagreement`)."""

    selector_name: ClassVar[str | None] = "disagreement"

    def step_scores(self, model: SelectionModel, positions: np.ndarray, env_indices: np.ndarray) -> np.ndarray:
        return model.reference_disagreement(model.replay_observations(positions, env_indices))


@dataclass(frozen=True)
class TDErrorSelector(StepScoreSelector):
    """Segments of largest 1-step TD error on the proxy reward (the replay buffer's rewards, next states, dones)."""

    selector_name: ClassVar[str | None] = "td_error"

    def step_scores(self, model: SelectionModel, positions: np.ndarray, env_indices: np.ndarray) -> np.ndarray:
        order = np.argsort(env_indices, kind="stable")  # transitions are read env by env
        errors = np.empty(len(positions))
        with th.no_grad():
            for start in range(0, len(order), BATCH_SIZE):
                chosen = order[start : start + BATCH_SIZE]
                samples = model.replay_transitions(positions[chosen], env_indices[chosen])
                errors[chosen] = model.td_errors(samples).cpu().numpy()
        return errors


@dataclass(frozen=True)
class NoveltySelector(StepScoreSelector):
    """Segments farthest, in the model's feature space, from the states already labeled.

    :param max_reference: labeled states compared with (evenly spaced over the labeled buffer when it holds more)
    """

    selector_name: ClassVar[str | None] = "novelty"
    max_reference: int = 4096

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.max_reference < 1:
            raise ValueError(f"max_reference must be >= 1, got {self.max_reference}")

    def step_scores(self, model: SelectionModel, positions: np.ndarray, env_indices: np.ndarray) -> np.ndarray:
        labels = model.labeled_buffer
        if len(labels) == 0:
            return np.zeros(len(positions))
        chosen = np.unique(np.linspace(0, len(labels) - 1, min(len(labels), self.max_reference)).astype(np.int64))
        with th.no_grad():
            reference = th.cat(
                [
                    model.state_features(model.labeled_observations(chosen[start : start + BATCH_SIZE]))
                    for start in range(0, len(chosen), BATCH_SIZE)
                ]
            )

            def nearest(observations: TensorObservations) -> th.Tensor:
                return th.cdist(model.state_features(observations), reference).min(dim=1).values

            return in_batches(nearest, model.replay_observations(positions, env_indices))


SELECTORS: dict[str, type[QuerySelector]] = {
    UNIFORM: UniformSelector,
    "uncertainty": UncertaintySelector,
    "disagreement": DisagreementSelector,
    "td_error": TDErrorSelector,
    "novelty": NoveltySelector,
}
QuerySelection = str | QuerySelector


def make_selector(selection: QuerySelection) -> QuerySelector:
    """The selector named ``selection`` (``"uniform"``, ``"uncertainty"``, ``"disagreement"``, ``"td_error"``,
    ``"novelty"``, or ``"<name>+uniform"``: a :class:`MixtureSelector` with a uniform share of 0.25), or the
    selector itself.

    :raises ValueError: for an unknown name or anything that is neither a name nor a :class:`QuerySelector`
    """
    if isinstance(selection, QuerySelector):
        return selection
    names = [*SELECTORS, *(f"{name}+{UNIFORM}" for name in SELECTORS if name != UNIFORM)]
    if not isinstance(selection, str):
        raise ValueError(f"query_selection must be one of {names} or a QuerySelector, got {selection!r}")
    base, plus, mixed = selection.partition("+")
    if base in SELECTORS and (not plus or (mixed == UNIFORM and base != UNIFORM)):
        selector = SELECTORS[base]()
        return MixtureSelector(selector) if plus else selector
    raise ValueError(f"Unknown query_selection {selection!r}: expected one of {names}, or a QuerySelector")


@dataclass(frozen=True)
class SegmentSelection:
    """The segments chosen for one iteration's queries, and why each was chosen.

    :param indices: (n,) the chosen segments' indices among the candidates, ascending (time order within an env)
    :param segments: the chosen segments, in that order
    :param names: per chosen segment, what chose it: the selector's name, or ``"uniform"`` for a uniform draw
    :param scores: per chosen segment, its score when it was chosen for it, ``None`` when drawn uniformly
    :param n_candidates: how many segments it was chosen from
    :param candidate_scores: (n_candidates,) every candidate's score; ``None`` when nothing was scored
    """

    indices: np.ndarray
    segments: list[Segment]
    names: list[str]
    scores: list[float | None]
    n_candidates: int
    candidate_scores: np.ndarray | None = None

    @property
    def pairs(self) -> list[tuple[int, Segment]]:
        """(segment index, segment) of each chosen segment, as ``make_queries`` takes them."""
        return [(int(index), segment) for index, segment in zip(self.indices, self.segments, strict=True)]

    def annotate(self, queries: Sequence[Query]) -> list[Query]:
        """``queries`` (one per chosen segment, in order) carrying why their segment was chosen."""
        if len(queries) != len(self.segments):
            raise ValueError(f"{len(queries)} queries for {len(self.segments)} chosen segments")
        return [
            dataclasses.replace(query, selection_name=name, selection_score=score)
            for query, name, score in zip(queries, self.names, self.scores, strict=True)
        ]

    def log_values(self) -> dict[str, float]:
        """What is logged each iteration under ``queries/``."""
        by_score = [score for score in self.scores if score is not None]
        values = {
            "queries/candidates": float(self.n_candidates),
            "queries/chosen_by_score": float(len(by_score)),
            "queries/chosen_uniformly": float(len(self.scores) - len(by_score)),
        }
        if self.candidate_scores is not None and len(self.candidate_scores):
            values["queries/score_candidates_mean"] = float(np.mean(self.candidate_scores))
            values["queries/score_candidates_max"] = float(np.max(self.candidate_scores))
        if by_score:
            values["queries/score_chosen_mean"] = float(np.mean(by_score))
            values["queries/score_chosen_min"] = float(np.min(by_score))
        return values


def select_segments(
    selector: QuerySelector, model: SelectionModel, segments: Sequence[Segment], n_queries: int
) -> SegmentSelection:
    """Choose ``n_queries`` of the candidate ``segments``: the top scores (ties in random order), and a mixture's
    uniform share drawn uniformly from the others.

    A :class:`UniformSelector` makes exactly the reference's one call to ``np.random.choice`` and scores nothing.
    """
    n_candidates = len(segments)
    if not 0 <= n_queries <= n_candidates:
        raise ValueError(f"Cannot choose {n_queries} of {n_candidates} segments")
    if isinstance(selector, UniformSelector):
        chosen = np.sort(np.random.choice(n_candidates, size=n_queries, replace=False))
        return SegmentSelection(chosen, [segments[i] for i in chosen], [UNIFORM] * n_queries, [None] * n_queries, n_candidates)
    n_uniform = selector.n_uniform(n_queries) if isinstance(selector, MixtureSelector) else 0
    scores = np.asarray(selector.score(model, segments), dtype=np.float64)
    if scores.shape != (n_candidates,) or np.isnan(scores).any() or np.isposinf(scores).any():
        raise ValueError(
            f"{selector.name} must score each of the {n_candidates} segments with a finite number or -inf, "
            f"got shape {scores.shape} with {int(np.isnan(scores).sum())} NaN"
        )
    tie_break = np.random.permutation(n_candidates)
    top = np.lexsort((tie_break, -scores))[: n_queries - n_uniform]
    rest = np.setdiff1d(np.arange(n_candidates), top)
    drawn = rest[np.random.choice(len(rest), size=n_uniform, replace=False)] if n_uniform else rest[:0]
    name = selector.selector.name if isinstance(selector, MixtureSelector) else selector.name
    picked = {**{int(i): (name, float(scores[i])) for i in top}, **{int(i): (UNIFORM, None) for i in drawn}}
    chosen = np.array(sorted(picked), dtype=np.int64)
    return SegmentSelection(
        chosen,
        [segments[i] for i in chosen],
        [picked[int(i)][0] for i in chosen],
        [picked[int(i)][1] for i in chosen],
        n_candidates,
        candidate_scores=scores,
    )


# BATCH_SIZE, in_batches, actor_features and q_features live in sb3_icopro.common.batching; re-exported here.
__all__ = [
    "BATCH_SIZE",
    "DEFAULT_UNIFORM_SHARE",
    "SELECTORS",
    "DisagreementSelector",
    "MixtureSelector",
    "NoveltySelector",
    "QuerySelection",
    "QuerySelector",
    "SegmentSelection",
    "SelectionModel",
    "StepScoreSelector",
    "TDErrorSelector",
    "UncertaintySelector",
    "UniformSelector",
    "actor_features",
    "in_batches",
    "make_selector",
    "q_features",
    "select_segments",
]
