"""The labeler contract: queries (segments of the agent's own play) go out, corrections come back.

Simulated labelers, recorded labels and people all implement :class:`Labeler`, so ICoPro cannot tell them apart.
"""

from __future__ import annotations

import pathlib
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Mapping, Sequence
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
    :param actions: (T,) the actions the agent took; ``(T, *action_shape)`` action vectors for a Box action space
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


Action = int | np.ndarray
"""A corrective action: an index of a Discrete space, or an action vector of a Box space."""


@dataclass(frozen=True, eq=False)
class Correction:
    """A labeler's answer to one query.

    :param actions: step index within the segment -> corrective action: an integer for a Discrete action space,
        an array of the space's shape for a Box one. Empty means "all good": every state of the segment is then
        labeled with the agent's own action.
    :param skipped: the labeler gave no answer (budget spent, query not looked at): the query adds no label
    """

    actions: Mapping[int, Action] = field(default_factory=dict)
    skipped: bool = False

    def __post_init__(self) -> None:
        if self.skipped and self.actions:
            raise ValueError("A skipped Correction cannot carry corrective actions")

    @property
    def all_good(self) -> bool:
        return not self.skipped and len(self.actions) == 0

    @property
    def status(self) -> str:
        """``"skipped"``, ``"all_good"`` or ``"corrected"`` (as the label store records it)."""
        return "skipped" if self.skipped else "all_good" if self.all_good else "corrected"

    def labeled_steps(self, length: int) -> list[int]:
        """The steps of a segment of ``length`` steps that this answer labels: every step when all good, the corrected
        steps (in order) otherwise, none when skipped."""
        if self.skipped:
            return []
        return list(range(length)) if self.all_good else sorted(int(step) for step in self.actions)

    def n_labels(self, length: int) -> int:
        """How many labels this answer adds to a segment of ``length`` steps."""
        if self.skipped:
            return 0
        return length if self.all_good else len(self.actions)

    def __eq__(self, other: object) -> bool:
        """The same answer: same steps, equal actions (action vectors compared element by element)."""
        if not isinstance(other, Correction):
            return NotImplemented
        if self.skipped != other.skipped or set(self.actions) != set(other.actions):
            return False
        return all(np.array_equal(self.actions[step], other.actions[step]) for step in self.actions)


def is_continuous(query: Query) -> bool:
    """Whether the query's actions are vectors (a Box action space): ``actions`` of shape ``(T, *action_shape)``."""
    return np.ndim(query.actions) > 1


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
    """Where answers are persisted before the algorithm uses them (see :mod:`sb3_icopro.labels.store`)."""

    def record(self, queries: Sequence[Query], corrections: Sequence[Correction], labeler_name: str) -> None:
        """Durably store the validated answers to ``queries``; return only once they are safe."""


@dataclass(frozen=True)
class StoredAnswer:
    """A labeler's answer to one query, as stored.

    :param run_id: the run that asked
    :param iteration: the query's iteration
    :param segment_index: the query's segment index within its iteration
    :param env_index: the vectorised env that played the segment
    :param agent_actions: (T,) the agent's actions over the segment; ``(T, *action_shape)`` float64 action vectors for
        a Box action space
    :param correction: the answer (its actions float64 vectors for a Box action space)
    :param labeler_name: who answered
    :param created_at: when it was stored (Unix time, seconds)
    :param selection_name: what chose the segment (``Query.selection_name``); ``None`` where unknown
    :param selection_score: its selection score (``Query.selection_score``); ``None`` where it had none
    """

    run_id: str
    iteration: int
    segment_index: int
    env_index: int
    agent_actions: np.ndarray
    correction: Correction
    labeler_name: str
    created_at: float
    selection_name: str | None = None
    selection_score: float | None = None


@dataclass(frozen=True)
class StoredLabel:
    """One label (a state and the action it should get), as stored.

    :param observation: the labeled state, as the labeler saw it (a dict of arrays for Dict spaces)
    :param agent_action: what the agent did there (an integer; a float64 action vector for a Box action space)
    :param action: the label action (the agent's own for an "all good" label; a vector for a Box action space)
    :param all_good: True when the label comes from an "all good" answer
    """

    run_id: str
    iteration: int
    segment_index: int
    env_index: int
    step: int
    observation: Observation
    agent_action: int | np.ndarray
    action: int | np.ndarray
    all_good: bool
    labeler_name: str
    created_at: float


class LabelSource(Protocol):
    """Where stored labels are read back from (a :class:`~sb3_icopro.labels.store.LabelStore`)."""

    @property
    def path(self) -> pathlib.Path:
        """The file the labels are read from."""

    def labels(self, run_id: str | None = None) -> Iterator[StoredLabel]:
        """Every stored label (of one run, or all), in the order they were recorded."""


def validate_corrections(
    queries: Sequence[Query],
    corrections: Sequence[Correction],
    action_space: spaces.Space | int | None = None,
    n_actions: int | None = None,
) -> None:
    """Check a labeler's answers against the contract before anything is stored.

    :param queries: the queries that were asked
    :param corrections: the labeler's answers
    :param action_space: the env's action space: ``Discrete`` (or its size, an int), where an action is an integer
        in ``0..n-1``; or ``Box``, where an action is an array of the space's shape, finite and within its bounds
    :param n_actions: the size of a discrete action space, instead of ``action_space``
    :raises InvalidCorrectionError: naming the query and step at fault (and, for a vector, the element)
    :raises TypeError: for another kind of action space, or when neither or both of ``action_space`` and
        ``n_actions`` are given
    """
    if (action_space is None) == (n_actions is None):
        raise TypeError("validate_corrections takes the action space (or n_actions for a discrete one), exactly one")
    check = _action_check(action_space if action_space is not None else n_actions)  # type: ignore[arg-type]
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
            problem = check(action)
            if problem is not None:
                raise InvalidCorrectionError(f"{where}, step {step}: {problem}")


ActionCheck = Callable[[Any], "str | None"]


def _action_check(action_space: spaces.Space | int) -> ActionCheck:
    """A function of one action that says what is wrong with it for ``action_space`` (``None`` when nothing)."""
    if isinstance(action_space, spaces.Discrete):
        return _discrete_check(int(action_space.n), int(action_space.start))
    if isinstance(action_space, spaces.Box):
        return _box_check(action_space)
    if isinstance(action_space, int | np.integer) and not isinstance(action_space, bool):
        return _discrete_check(int(action_space), 0)
    raise TypeError(f"Corrections are defined for Discrete and Box action spaces, not {action_space!r}")


def _discrete_check(n_actions: int, start: int) -> ActionCheck:
    def check(action: Any) -> str | None:
        if isinstance(action, bool) or not isinstance(action, int | np.integer):
            return f"action {action!r} is not an integer"
        if not start <= action < start + n_actions:
            return f"action {action} is outside the action space ({start}..{start + n_actions - 1})"
        return None

    return check


def _box_check(space: spaces.Box) -> ActionCheck:
    low, high = space.low.astype(np.float64), space.high.astype(np.float64)

    def check(action: Any) -> str | None:
        array = np.asarray(action)
        if array.dtype.kind not in "fiu":
            return f"action {action!r} is not an array of numbers (the action space is {space})"
        if array.shape != space.shape:
            return f"action of shape {array.shape}, the action space's is {space.shape}"
        values = array.astype(np.float64)
        for index in np.ndindex(space.shape):
            value = values[index]
            element = f"element {index[0] if len(index) == 1 else index}"
            if not np.isfinite(value):
                return f"action {element} is {value}, not a finite number"
            if not low[index] <= value <= high[index]:
                return f"action {element} = {value:g} is outside the action space's bounds [{low[index]:g}, {high[index]:g}]"
        return None

    return check
