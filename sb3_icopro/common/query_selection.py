"""Which segments to show the labeler: query selection.

Each iteration, the newest steps are cut into candidate segments (:func:`~sb3_icopro.common.segments.cut_segments`)
and ``queries_per_iteration`` of them are queried. The reference draws them uniformly; a :class:`QuerySelector`
instead scores every candidate from the model and the replay data, and the top-scoring ones are queried (ties broken
at random). A :class:`MixtureSelector` draws a share of the queries uniformly from the rest, so that selection never
starves parts of the state space.

Built-in selectors score each state of a segment and average over its steps (``reduce="max"`` takes its highest):

- :class:`UncertaintySelector` (``"uncertainty"``): minus the gap between the greedy action's Q-value and the
  runner-up's, so the smallest gap scores highest;
- :class:`DisagreementSelector` (``"disagreement"``): 1 where the online and target networks' greedy actions differ;
- :class:`TDErrorSelector` (``"td_error"``): the 1-step TD error on the proxy reward, ``|r + gamma (1 - done)
  max_a Q_target(s', a) - Q(s, a)|``, from the replay buffer's rewards, next observations and dones;
- :class:`NoveltySelector` (``"novelty"``): the distance, in the Q-network's feature space (the output of its features
  extractor and hidden layers, before the last linear layer), to the nearest labeled state; 0 everywhere while no
  state is labeled, so the first queries are drawn uniformly.

With continuous actions (``ICoProSAC``, ``PVPTD3``: an actor and twin critics, no Q-network to argmax) the same
names score the actor-critic's analogues (:func:`is_actor_critic` tells them apart):

- ``"uncertainty"``: the spread of the critics' values of the actor's deterministic action, ``max_i Q_i - min_i Q_i``;
- ``"disagreement"``: the distance (:func:`~sb3_icopro.common.losses.action_distance`, a share of the action range)
  between the actor's deterministic action and its reference's (``reference_actions``: ICoProSAC's pseudo-label
  actor, TD3's target actor);
- ``"td_error"``: ``|r + gamma (1 - done) min_i Q_target_i(s', mu(s')) - min_i Q_i(s, a)|``, with the actor's
  deterministic next action and no entropy bonus;
- ``"novelty"``: the distance in the actor's feature space (its features extractor and hidden layers).
"""

from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Literal, TypeGuard

import numpy as np
import torch as th
from stable_baselines3.common.utils import obs_as_tensor
from torch import nn

from sb3_icopro.common.diagnostics import q_values_in_batches
from sb3_icopro.common.losses import action_distance, td_targets
from sb3_icopro.common.policies import DuelingHead
from sb3_icopro.common.replay import observations_at, transitions_at
from sb3_icopro.common.segments import Segment
from sb3_icopro.labels.types import Query

if TYPE_CHECKING:
    from sb3_icopro.common.corrective_dqn import CorrectiveDQN

Reduce = Literal["mean", "max"]
REDUCTIONS: tuple[Reduce, ...] = ("mean", "max")
UNIFORM = "uniform"
#: The uniform share of a mixture named ``"<selector>+uniform"``.
DEFAULT_UNIFORM_SHARE = 0.25
#: States evaluated per forward pass.
BATCH_SIZE = 256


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
    def score(self, model: CorrectiveDQN, segments: Sequence[Segment]) -> np.ndarray:
        """Score each candidate segment; the higher, the sooner it is queried.

        Called between collection and training, with the networks in evaluation mode.

        :param model: the algorithm (its ``q_net``, ``q_net_target``, ``replay_buffer``, ``labeled_buffer``, ...)
        :param segments: the candidates, segments of the newest iteration in the replay buffer
        :return: (len(segments),) finite scores, or ``-inf``
        """


@dataclass(frozen=True)
class UniformSelector(QuerySelector):
    """The reference's choice: segments drawn uniformly without replacement; nothing is scored."""

    selector_name: ClassVar[str | None] = UNIFORM

    def score(self, model: CorrectiveDQN, segments: Sequence[Segment]) -> np.ndarray:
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

    def score(self, model: CorrectiveDQN, segments: Sequence[Segment]) -> np.ndarray:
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
    def step_scores(self, model: CorrectiveDQN, positions: np.ndarray, env_indices: np.ndarray) -> np.ndarray:
        """(N,) a score per step at (``positions``, ``env_indices``) of the replay buffer."""

    def score(self, model: CorrectiveDQN, segments: Sequence[Segment]) -> np.ndarray:
        if not segments:
            return np.zeros(0)
        positions = np.concatenate([segment.positions for segment in segments])
        env_indices = np.concatenate([np.full(len(segment.positions), segment.env_index) for segment in segments])
        steps = np.asarray(self.step_scores(model, positions, env_indices), dtype=np.float64)
        pieces = np.split(steps, np.cumsum([len(segment.positions) for segment in segments])[:-1])
        return np.array([piece.mean() if self.reduce == "mean" else piece.max() for piece in pieces])


@dataclass(frozen=True)
class UncertaintySelector(StepScoreSelector):
    """Segments where the greedy action's Q-value is closest to the runner-up's: score ``-(Q_1st - Q_2nd)``."""

    selector_name: ClassVar[str | None] = "uncertainty"

    def step_scores(self, model: CorrectiveDQN, positions: np.ndarray, env_indices: np.ndarray) -> np.ndarray:
        if is_actor_critic(model):

            def critics_spread(observations: th.Tensor | dict[str, th.Tensor]) -> th.Tensor:
                values = th.cat(model.critic(observations, model.deterministic_actions(observations)), dim=1)
                return (values.max(dim=1).values - values.min(dim=1).values).reshape(-1)

            return in_batches(critics_spread, replay_observations(model, positions, env_indices))
        q_values = q_values_in_batches(model.q_net, replay_observations(model, positions, env_indices), BATCH_SIZE)
        if q_values.shape[1] < 2:
            return np.zeros(len(q_values))
        top_two = np.sort(q_values, axis=1)[:, -2:]
        return top_two[:, 0] - top_two[:, 1]


@dataclass(frozen=True)
class DisagreementSelector(StepScoreSelector):
    """Segments where the online and target networks' greedy actions differ: the share of such steps."""

    selector_name: ClassVar[str | None] = "disagreement"

    def step_scores(self, model: CorrectiveDQN, positions: np.ndarray, env_indices: np.ndarray) -> np.ndarray:
        observations = replay_observations(model, positions, env_indices)
        if is_actor_critic(model):

            def distance(batch: th.Tensor | dict[str, th.Tensor]) -> th.Tensor:
                return action_distance(model.deterministic_actions(batch), model.reference_actions(batch))

            return in_batches(distance, observations)
        online = q_values_in_batches(model.q_net, observations, BATCH_SIZE).argmax(axis=1)
        target = q_values_in_batches(model.q_net_target, observations, BATCH_SIZE).argmax(axis=1)
        return (online != target).astype(np.float64)


@dataclass(frozen=True)
class TDErrorSelector(StepScoreSelector):
    """Segments of largest 1-step TD error on the proxy reward (the replay buffer's rewards, next states, dones)."""

    selector_name: ClassVar[str | None] = "td_error"

    def step_scores(self, model: CorrectiveDQN, positions: np.ndarray, env_indices: np.ndarray) -> np.ndarray:
        assert model.replay_buffer is not None
        order = np.argsort(env_indices, kind="stable")  # transitions_at reads env by env
        errors = np.empty(len(positions))
        with th.no_grad():
            for start in range(0, len(order), BATCH_SIZE):
                chosen = order[start : start + BATCH_SIZE]
                samples = transitions_at(model.replay_buffer, positions[chosen], env_indices[chosen], model._vec_normalize_env)
                if is_actor_critic(model):
                    q_taken = model.min_q(samples.observations, samples.actions)
                    next_actions = model.deterministic_actions(samples.next_observations)
                    next_values = th.cat(model.critic_target(samples.next_observations, next_actions), dim=1)
                    target = td_targets(next_values.min(dim=1, keepdim=True).values, samples, model.gamma)
                else:
                    q_taken = model.q_net(samples.observations).gather(1, samples.actions.long())
                    target = td_targets(
                        model.q_net_target(samples.next_observations), samples, model.gamma, model.value_rescaling
                    )
                errors[chosen] = (target - q_taken).abs().squeeze(1).cpu().numpy()
        return errors


@dataclass(frozen=True)
class NoveltySelector(StepScoreSelector):
    """Segments farthest, in the Q-network's feature space, from the states already labeled.

    :param max_reference: labeled states compared with (evenly spaced over the labeled buffer when it holds more)
    """

    selector_name: ClassVar[str | None] = "novelty"
    max_reference: int = 4096

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.max_reference < 1:
            raise ValueError(f"max_reference must be >= 1, got {self.max_reference}")

    def step_scores(self, model: CorrectiveDQN, positions: np.ndarray, env_indices: np.ndarray) -> np.ndarray:
        labels = model.labeled_buffer
        if len(labels) == 0:
            return np.zeros(len(positions))
        chosen = np.unique(np.linspace(0, len(labels) - 1, min(len(labels), self.max_reference)).astype(np.int64))

        def features(observations: th.Tensor | dict[str, th.Tensor]) -> th.Tensor:
            return (
                actor_features(model.actor, observations) if is_actor_critic(model) else q_features(model.q_net, observations)
            )

        with th.no_grad():
            reference = th.cat(
                [
                    features(labels.get(chosen[start : start + BATCH_SIZE], model._vec_normalize_env)[0])
                    for start in range(0, len(chosen), BATCH_SIZE)
                ]
            )

            def nearest(observations: th.Tensor | dict[str, th.Tensor]) -> th.Tensor:
                return th.cdist(features(observations), reference).min(dim=1).values

            return in_batches(nearest, replay_observations(model, positions, env_indices))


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
    selector: QuerySelector, model: CorrectiveDQN, segments: Sequence[Segment], n_queries: int
) -> SegmentSelection:
    """Choose ``n_queries`` of the candidate ``segments``: the top scores (ties in random order), and a mixture's
    uniform share drawn uniformly from the others.

    A :class:`UniformSelector` makes exactly the reference's (and sb3-icopro 0.2's) one call to ``np.random.choice``,
    so a seeded run draws the same segments as before query selection existed.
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


# ---------------------------------------------------------------------------------------------- model quantities
def replay_observations(
    model: CorrectiveDQN, positions: np.ndarray, env_indices: np.ndarray
) -> th.Tensor | dict[str, th.Tensor]:
    """The stored observations at (``positions``, ``env_indices``), normalised as in training, on the model's device."""
    assert model.replay_buffer is not None
    buffer = model.replay_buffer
    observations = buffer._normalize_obs(observations_at(buffer, positions, env_indices), model._vec_normalize_env)  # type: ignore[arg-type]
    return obs_as_tensor(observations, model.device)


def in_batches(function: Callable[[Any], th.Tensor], observations: th.Tensor | dict[str, th.Tensor]) -> np.ndarray:
    """``function`` (a per-state tensor) over ``observations`` in batches of :data:`BATCH_SIZE`, without gradients."""
    first = next(iter(observations.values())) if isinstance(observations, dict) else observations
    parts = []
    with th.no_grad():
        for start in range(0, len(first), BATCH_SIZE):
            if isinstance(observations, dict):
                batch: Any = {key: value[start : start + BATCH_SIZE] for key, value in observations.items()}
            else:
                batch = observations[start : start + BATCH_SIZE]
            parts.append(function(batch).cpu().numpy())
    return np.concatenate(parts) if parts else np.zeros(0)


def is_actor_critic(model: object) -> TypeGuard[Any]:
    """Whether ``model`` is an actor-critic of the corrective loop (``ICoProSAC``, ``PVPTD3``: Box actions, an actor
    and critics) rather than a Q-network one (``ICoPro`` and its baselines). (Narrowed to ``Any``: their actor and
    critics are SB3's SAC or TD3 attributes, which the mixin ``CorrectiveActorCritic`` does not declare.)"""
    return not hasattr(model, "q_net") and hasattr(model, "actor") and hasattr(model, "critic")


def actor_features(actor: nn.Module, observations: th.Tensor | dict[str, th.Tensor]) -> th.Tensor:
    """An SB3 actor's features of ``observations``: its features extractor, then its hidden layers (SAC's
    ``latent_pi``; TD3's ``mu`` without its last linear layer and tanh), i.e. what its action layer reads.

    :return: (N, features) float tensor
    """
    features = actor.extract_features(observations, actor.features_extractor)  # type: ignore[operator]
    if isinstance(getattr(actor, "latent_pi", None), nn.Module):
        return actor.latent_pi(features)  # type: ignore[operator]
    mu = getattr(actor, "mu", None)
    if isinstance(mu, nn.Sequential) and len(mu) > 2:
        return mu[:-2](features)
    return features


def q_features(q_net: nn.Module, observations: th.Tensor | dict[str, th.Tensor]) -> th.Tensor:
    """The Q-network's features of ``observations``: its features extractor, then its hidden layers (a dueling
    network's shared trunk), i.e. what its last linear layer reads.

    :param q_net: an SB3 ``QNetwork`` or a :class:`~sb3_icopro.common.policies.DuelingQNetwork`
    :return: (N, features) float tensor
    """
    features = q_net.extract_features(observations, q_net.features_extractor)  # type: ignore[operator]
    head = q_net.q_net
    if isinstance(head, DuelingHead):
        return head.trunk(features)
    if isinstance(head, nn.Sequential) and len(head) > 1:
        return head[:-1](features)
    return features


__all__ = [
    "DEFAULT_UNIFORM_SHARE",
    "SELECTORS",
    "DisagreementSelector",
    "MixtureSelector",
    "NoveltySelector",
    "QuerySelection",
    "QuerySelector",
    "SegmentSelection",
    "StepScoreSelector",
    "TDErrorSelector",
    "UncertaintySelector",
    "UniformSelector",
    "actor_features",
    "is_actor_critic",
    "make_selector",
    "q_features",
    "replay_observations",
    "select_segments",
]
