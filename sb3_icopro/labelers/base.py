"""The labeler contract: queries (segments of the agent's own play) go out, corrections come back.

Simulated labelers, recorded labels and people all implement :class:`Labeler`, so ICoPro cannot tell them apart.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from gymnasium import spaces

Observation = np.ndarray | dict[str, np.ndarray]


def observation_length(observations: Observation) -> int:
    """Number of states in a batch of observations (an array, or a dict of arrays sharing their first axis)."""
    if isinstance(observations, dict):
        return len(next(iter(observations.values())))
    return len(observations)


@dataclass(frozen=True)
class Query:
    """One segment of the agent's recent play, shown to a labeler.

    :param observations: ``(T, *obs_shape)`` the states as the environment gave them (a dict of such arrays for Dict
        spaces): after ``VecFrameStack`` and ``VecTransposeImage``, before ``VecNormalize`` (raw, as SB3's replay
        buffer stores them; the policy sees them normalised)
    :param actions: (T,) the actions the agent took
    :param rewards: (T,) the proxy rewards it received
    :param infos: T info dicts from the environment, one per step
    :param iteration: the ICoPro iteration that produced the segment (1-based)
    :param segment_index: index of the segment among this iteration's candidate segments
    :param buffer_positions: (T,) positions of the steps in the environment replay buffer
    :param env_index: which of the vectorised environments played the segment
    :param frames: T RGB frames (H, W, 3) of the states, only when the labeler asked for them
    :param action_names: human-readable name of each action, when the environment provides them
    :param n_actions: size of the discrete action space, when known
    :param selection_name: what chose the segment (see :mod:`sb3_icopro.common.query_selection`): a selector's
        name (``"uncertainty"``, ...) when chosen for its score, ``"uniform"`` when drawn uniformly; ``None`` when
        unknown (a query built by hand, or read back from an older record)
    :param selection_score: the selector's score of the segment when it was chosen for it, else ``None``
    """

    observations: Observation
    actions: np.ndarray
    rewards: np.ndarray
    infos: Sequence[Mapping[str, Any]]
    iteration: int
    segment_index: int
    buffer_positions: np.ndarray
    env_index: int = 0
    frames: Sequence[np.ndarray] | None = None
    action_names: Sequence[str] | None = None
    n_actions: int | None = None
    selection_name: str | None = None
    selection_score: float | None = None

    def __post_init__(self) -> None:
        length = len(self.actions)
        if length == 0:
            raise ValueError("A query needs at least one step")
        lengths = {
            "observations": observation_length(self.observations),
            "rewards": len(self.rewards),
            "infos": len(self.infos),
            "buffer_positions": len(self.buffer_positions),
        }
        if self.frames is not None:
            lengths["frames"] = len(self.frames)
        wrong = {name: n for name, n in lengths.items() if n != length}
        if wrong:
            raise ValueError(f"Query fields must all have {length} steps (len(actions)); got {wrong}")

    def __len__(self) -> int:
        return len(self.actions)

    @property
    def key(self) -> tuple[int, int]:
        """(iteration, segment_index): identifies the query within a run."""
        return (self.iteration, self.segment_index)


@dataclass(frozen=True)
class Correction:
    """A labeler's answer to one query.

    :param actions: step index within the segment -> corrective action. Empty means "all good": every state of the
        segment is then labeled with the agent's own action.
    :param skipped: the labeler gave no answer (budget spent, query not looked at): the query adds no label
    """

    actions: Mapping[int, int] = field(default_factory=dict)
    skipped: bool = False

    def __post_init__(self) -> None:
        if self.skipped and self.actions:
            raise ValueError("A skipped Correction cannot carry corrective actions")

    @property
    def all_good(self) -> bool:
        return not self.skipped and len(self.actions) == 0


class InvalidCorrectionError(ValueError):
    """A labeler's answers break the contract; nothing of the batch was stored."""


class Labeler(ABC):
    """A source of corrective actions.

    Subclasses implement :meth:`label`. Set ``needs_frames = True`` when the labeler looks at rendered frames
    (a person does; simulated labelers usually read observations or infos).
    """

    needs_frames: bool = False

    @abstractmethod
    def label(self, queries: Sequence[Query]) -> list[Correction]:
        """Answer each query.

        :param queries: the segments to look at
        :return: one :class:`Correction` per query, in the same order
        """

    def preferred_actions(self, query: Query) -> np.ndarray | None:
        """The action the labeler would take at each state of the query, when it can say; ``None`` otherwise.

        For diagnostics (how often the labeler disagrees with the agent, which corrections it chose among those it
        could have made); it labels nothing. The default says nothing: a person or a recording cannot say.

        :param query: a segment, asked about or not
        :return: (T,) one action per state of ``query``, or ``None``
        """
        return None

    def training_ended(self) -> None:
        """Called when ``learn()`` returns: no query comes until training starts again. The default does nothing
        (the web labeler tells its page that the run has finished)."""
        return None

    @property
    def name(self) -> str:
        """A short name for logs and the label store."""
        return type(self).__name__


class LabelSink(Protocol):
    """Where answers are persisted before the algorithm uses them (see :mod:`sb3_icopro.labelers.store`)."""

    def record(self, queries: Sequence[Query], corrections: Sequence[Correction], labeler_name: str) -> None:
        """Durably store the validated answers to ``queries``; return only once they are safe."""


def validate_corrections(
    queries: Sequence[Query],
    corrections: Sequence[Correction],
    n_actions: int | None = None,
    action_space: spaces.Space | None = None,
) -> None:
    """Check a labeler's answers against the contract before anything is stored.

    :param queries: the queries that were asked
    :param corrections: the labeler's answers
    :param n_actions: size of the discrete action space (give it or ``action_space``)
    :param action_space: the action space: ``Discrete``, or ``Box`` (each corrective action is then a vector of the
        space's shape, finite, within its bounds)
    :raises InvalidCorrectionError: naming the query and step at fault
    """
    space: int | spaces.Box
    if isinstance(action_space, spaces.Box):
        space = action_space
    elif isinstance(action_space, spaces.Discrete):
        space = int(action_space.n)
    elif n_actions is not None and action_space is None:
        space = n_actions
    else:
        raise TypeError(f"validate_corrections needs n_actions or a Discrete or Box action_space, got {action_space!r}")
    if not isinstance(corrections, Sequence) or len(corrections) != len(queries):
        got = len(corrections) if isinstance(corrections, Sequence) else type(corrections).__name__
        raise InvalidCorrectionError(f"The labeler must return one Correction per query: {len(queries)} asked, got {got}")
    for query, correction in zip(queries, corrections, strict=True):
        where = f"query (iteration {query.iteration}, segment {query.segment_index})"
        if not isinstance(correction, Correction):
            raise InvalidCorrectionError(f"Answer to {where} is a {type(correction).__name__}, not a Correction")
        for step, action in correction.actions.items():
            if isinstance(step, bool) or not isinstance(step, int | np.integer):
                raise InvalidCorrectionError(f"{where}: step index {step!r} is not an integer")
            if not 0 <= step < len(query):
                raise InvalidCorrectionError(f"{where}: step {step} is outside the segment (length {len(query)})")
            if isinstance(space, spaces.Box):
                problem = box_action_problem(action, space)
                if problem is not None:
                    raise InvalidCorrectionError(f"{where}, step {step}: {problem}")
                continue
            if isinstance(action, bool) or not isinstance(action, int | np.integer):
                raise InvalidCorrectionError(f"{where}, step {step}: action {action!r} is not an integer")
            if not 0 <= action < space:
                raise InvalidCorrectionError(
                    f"{where}, step {step}: action {action} is outside the action space (0..{space - 1})"
                )


def box_action_problem(action: Any, action_space: spaces.Box) -> str | None:
    """What is wrong with ``action`` as an action of the Box ``action_space`` (its shape, a value that is not
    finite, or one outside the bounds), or ``None`` when it is a valid action."""
    try:
        array = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        return f"action {action!r} is not a vector of numbers"
    if array.shape != action_space.shape:
        return f"action {action!r} has shape {array.shape}, the action space {action_space.shape}"
    if not np.all(np.isfinite(array)):
        return f"action {array.tolist()} is not finite"
    outside = (array < action_space.low) | (array > action_space.high)
    if np.any(outside):
        return (
            f"action {array.tolist()} is outside the action space's bounds "
            f"[{action_space.low.tolist()}, {action_space.high.tolist()}] at {np.flatnonzero(outside).tolist()}"
        )
    return None
