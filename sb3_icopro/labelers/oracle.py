"""A trained model (or any object with ``predict``) used as a simulated labeler."""

from __future__ import annotations

import importlib
import pathlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecNormalize

from sb3_icopro.experts.base import ScriptedExpert
from sb3_icopro.labels.types import Correction, Labeler, Query, is_continuous


class Predictor(Protocol):
    """Anything with SB3's ``predict`` signature: an SB3 model, or a scripted expert."""

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = False
    ) -> tuple[np.ndarray, Any]: ...


def q_values_of(
    model: Any,
    observations: np.ndarray | dict[str, np.ndarray],
    infos: Sequence[Mapping[str, Any]] | None = None,
) -> np.ndarray | None:
    """Per-action values (N, n_actions) of the model's states, or ``None`` when it has none.

    DQN-family policies expose ``q_net``; QR-DQN's quantiles are averaged into expected values. A
    :class:`ScriptedExpert` gives its :meth:`~ScriptedExpert.predict_values` (``None`` when it has no values).

    :param model: an SB3 model, a scripted expert, or any object with ``predict``
    :param observations: a batch of observations
    :param infos: the steps' info dicts, one per observation, for a scripted expert (ignored otherwise)
    """
    if isinstance(model, ScriptedExpert):
        return model.predict_values(observations, infos=infos)  # type: ignore[arg-type]
    policy = getattr(model, "policy", None)
    if policy is None or not hasattr(policy, "obs_to_tensor"):
        return None
    obs_tensor, _ = policy.obs_to_tensor(observations)
    with th.no_grad():
        if hasattr(policy, "q_net"):
            return policy.q_net(obs_tensor).cpu().numpy()
        if hasattr(policy, "quantile_net"):
            return policy.quantile_net(obs_tensor).mean(dim=1).cpu().numpy()
    return None


def has_q_values(model: Any) -> bool:
    """Whether :func:`q_values_of` can score every action of ``model``, judged without asking it: a DQN-family
    policy (``q_net`` or ``quantile_net``), or a :class:`ScriptedExpert` that implements
    :meth:`~ScriptedExpert.action_values`."""
    if isinstance(model, ScriptedExpert):
        return type(model).action_values is not ScriptedExpert.action_values
    policy = getattr(model, "policy", None)
    return hasattr(policy, "obs_to_tensor") and (hasattr(policy, "q_net") or hasattr(policy, "quantile_net"))


_ALGORITHM_MODULES = ("stable_baselines3", "sb3_contrib", "sb3_icopro")


def _simplify(name: str) -> str:
    return name.lower().replace("_", "").replace("-", "")


def algorithm_class(name: str) -> type[Any]:
    """The SB3, sb3-contrib or sb3-icopro algorithm class called ``name`` (``"dqn"``, ``"qrdqn"``, ...)."""
    known: dict[str, type[Any]] = {}
    for module_name in _ALGORITHM_MODULES:
        try:
            module = importlib.import_module(module_name)
        except ImportError:  # sb3-contrib is optional
            continue
        for attribute in getattr(module, "__all__", []):
            value = getattr(module, attribute)
            if isinstance(value, type) and hasattr(value, "load") and hasattr(value, "predict"):
                known.setdefault(_simplify(attribute), value)
    wanted = _simplify(name)
    if wanted not in known:
        raise ValueError(
            f"Unknown algorithm {name!r}: expected one of {sorted(known)} (sb3-contrib must be installed for its own)"
        )
    return known[wanted]


CORRECTION_RULES = ("q_diff", "earliest")


@dataclass(frozen=True)
class _Opinion:
    """What the oracle thinks of the states of one query (kept between :meth:`OracleLabeler.label` and
    :meth:`OracleLabeler.preferred_actions`).

    :param actions: (T,) the oracle's action in each state
    :param values: (T, n_actions) its value of each action, or ``None`` when it has none (or none was asked for)
    """

    actions: np.ndarray
    values: np.ndarray | None


class OracleLabeler(Labeler):
    """Corrects the agent with another policy's actions.

    Among the states where the oracle's action differs from the agent's, it corrects (``correct_by``):

    - ``"q_diff"`` (the reference rule, the default): those of largest ``q_diff = Q(s, a_oracle) - Q(s, a_agent)
      > 0``, with the model's Q-values (DQN family) or a scripted expert's
      :meth:`~sb3_icopro.experts.ScriptedExpert.action_values`. An oracle without values (a PPO, a scripted expert
      that scores no actions) falls back to the earliest disagreements;
    - ``"earliest"``: the earliest ones, whatever the values.

    With a ``Box`` action space (queries whose ``actions`` are ``(T, *action_shape)`` vectors) the oracle disagrees
    where the agent's action is farther than ``tolerance`` from its own in some dimension; the size of a disagreement
    is the largest ``|a_oracle - a_agent| / tolerance`` over the dimensions, and ``"q_diff"`` corrects the largest
    first. A segment where every action is within tolerance is "all good". The corrective action is the oracle's
    action vector.

    :param model: the oracle: an SB3 model, or any object with ``predict(obs, deterministic=True)``
    :param corrections_per_segment: how many states of a segment to correct at most (reference: 1);
        ``None`` corrects every state that needs it
    :param correct_by: which disagreements to correct first: ``"q_diff"`` or ``"earliest"`` (see above)
    :param tolerance: for action vectors, the difference (per dimension, or one for all) under which the agent's
        action counts as the oracle's own; ``None`` takes the model's ``action_tolerance`` (the continuous scripted
        experts have one). Not used with discrete actions
    :param vec_normalize: the oracle's own ``VecNormalize``, for an oracle trained on normalised observations (e.g.
        rl-zoo3's ``vecnormalize.pkl``, read with ``VecNormalize.load``): queries carry raw observations, which its
        statistics then normalise before the oracle is asked. ``None``: the oracle reads raw observations
    """

    _CACHE_SIZE = 4096  # opinions kept for :meth:`preferred_actions` between two calls of :meth:`label`

    def __init__(
        self,
        model: Predictor,
        corrections_per_segment: int | None = 1,
        correct_by: str = "q_diff",
        vec_normalize: VecNormalize | None = None,
        tolerance: float | Sequence[float] | None = None,
    ) -> None:
        if corrections_per_segment is not None and corrections_per_segment < 1:
            raise ValueError(f"corrections_per_segment must be >= 1 or None, got {corrections_per_segment}")
        if correct_by not in CORRECTION_RULES:
            raise ValueError(
                f"correct_by must be one of {CORRECTION_RULES} (largest value gap first, or earliest state first), "
                f"got {correct_by!r}"
            )
        self.model = model
        self.corrections_per_segment = corrections_per_segment
        self.correct_by = correct_by
        self.vec_normalize = vec_normalize
        if tolerance is not None and not np.all(np.asarray(tolerance, dtype=np.float64) > 0):
            raise ValueError(f"tolerance must be > 0 in every action dimension, got {tolerance}")
        self.tolerance = tolerance
        # The opinions formed by the last call of label() (and by preferred_actions() since), so that
        # preferred_actions() on the same queries costs nothing: query_key -> (query, opinion).
        self._opinions: dict[tuple[int, int, int], tuple[Query, _Opinion]] = {}

    @classmethod
    def from_checkpoint(
        cls,
        path: str | pathlib.Path,
        algo: str | type[Any] = "dqn",
        corrections_per_segment: int | None = 1,
        custom_objects: dict[str, Any] | None = None,
        correct_by: str = "q_diff",
        vec_normalize: VecNormalize | None = None,
        tolerance: float | Sequence[float] | None = None,
    ) -> OracleLabeler:
        """An oracle from a model saved by SB3 or sb3-contrib (``model.save(path)``), loaded on the CPU.

        The expert must be shown observations preprocessed exactly as during its training (same wrappers, frame
        stack, channel order): queries carry the observations of the model being trained, as its env gives them
        before any ``VecNormalize``, so train the expert on the same environment factory, or the labels will be
        garbage without any error. An expert trained with ``VecNormalize`` needs its statistics: ``vec_normalize``.

        :param path: the ``.zip`` checkpoint
        :param algo: the algorithm that saved it: a name such as ``"dqn"``, ``"qrdqn"``, ``"ppo"``,
            ``"recurrent_ppo"``, ``"icopro"`` (case, ``-`` and ``_`` ignored), or the class itself
        :param corrections_per_segment: see :class:`OracleLabeler`
        :param custom_objects: passed to the algorithm's ``load`` (e.g. to replace schedules saved by an older
            version)
        :param correct_by: see :class:`OracleLabeler`
        :param vec_normalize: see :class:`OracleLabeler`
        :param tolerance: see :class:`OracleLabeler`
        """
        path = pathlib.Path(path)
        if not path.exists() and not path.with_suffix(".zip").exists():
            raise FileNotFoundError(f"No model checkpoint at {path}")
        algo_class = algorithm_class(algo) if isinstance(algo, str) else algo
        model = algo_class.load(path, device="cpu", custom_objects=custom_objects)
        return cls(
            model,
            corrections_per_segment=corrections_per_segment,
            correct_by=correct_by,
            vec_normalize=vec_normalize,
            tolerance=tolerance,
        )

    def label(self, queries: Sequence[Query]) -> list[Correction]:
        opinions = [self._opinion(query) for query in queries]
        self._opinions = {query_key(query): (query, opinion) for query, opinion in zip(queries, opinions, strict=True)}
        return [self._correct(query, opinion) for query, opinion in zip(queries, opinions, strict=True)]

    def preferred_actions(self, query: Query) -> np.ndarray:
        """The action the oracle would take in each state of ``query`` (T,), whether or not :meth:`label` corrects it.

        Where the oracle has values and values the agent's action as highly as its own (a tie, ``q_diff <= 0``),
        the agent's action: the oracle would not correct it, so it does not count as a disagreement. The oracle is
        not asked again about a query of the last :meth:`label` call.
        """
        opinion = self._opinion(query)
        if is_continuous(query):
            gaps = self._gaps(query, opinion)
            return np.where((gaps > 1.0).reshape(-1, *[1] * (query.actions.ndim - 1)), opinion.actions, query.actions)
        if opinion.values is None:
            return opinion.actions
        steps = np.arange(len(query))
        q_diff = opinion.values[steps, opinion.actions] - opinion.values[steps, query.actions]
        return np.where(q_diff > 0, opinion.actions, query.actions)

    @property
    def has_action_values(self) -> bool:
        """Whether the oracle scores every action (see :func:`has_q_values`), so :meth:`action_values` can answer."""
        return has_q_values(self.model)

    def action_values(self, query: Query) -> np.ndarray:
        """The oracle's value of each action in each state of ``query``, (T, n_actions), larger is better: the values
        its ``"q_diff"`` rule compares (asked once per query, whatever ``correct_by``).

        :raises ValueError: for action vectors (a Box action space), or an oracle without values
        """
        if is_continuous(query):
            raise ValueError(f"{self.name} has action values for discrete actions only, the query's are vectors")
        opinion = self._opinion(query)
        if opinion.values is None:
            observations = self._observations(query)
            if isinstance(self.model, ScriptedExpert):
                values = self.model.predict_values(observations, infos=query.infos)  # type: ignore[arg-type]
            else:
                values = q_values_of(self.model, observations)
            if values is None:
                raise ValueError(
                    f"{self.name} has no action values: its model must be of the DQN family (q_net, quantile_net) "
                    "or a scripted expert with action_values"
                )
            opinion = _Opinion(opinion.actions, np.asarray(values, dtype=np.float64))
            self._opinions[query_key(query)] = (query, opinion)
        return np.asarray(opinion.values)

    def _observations(self, query: Query) -> Any:
        """The query's observations as the oracle reads them (normalised by its ``vec_normalize``, if any)."""
        if self.vec_normalize is not None:
            return self.vec_normalize.normalize_obs(query.observations)  # type: ignore[arg-type]
        return query.observations

    def _opinion(self, query: Query) -> _Opinion:
        key = query_key(query)
        cached = self._opinions.get(key)
        if cached is not None and same_states(cached[0], query):
            return cached[1]
        opinion = self._ask_oracle(query)
        if len(self._opinions) >= self._CACHE_SIZE:
            self._opinions.clear()
        self._opinions[key] = (query, opinion)
        return opinion

    def _ask_oracle(self, query: Query) -> _Opinion:
        wants_values = self.correct_by == "q_diff" and not is_continuous(query)
        observations = self._observations(query)
        if isinstance(self.model, ScriptedExpert):
            # Scripted experts may read the step's info (e.g. the emulator RAM).
            if wants_values:
                actions, values = self.model.predict_with_values(observations, infos=query.infos)  # type: ignore[arg-type]
            else:
                actions, _ = self.model.predict(observations, infos=query.infos)  # type: ignore[arg-type]
                values = None
        else:
            actions, _ = self.model.predict(observations, deterministic=True)
            values = q_values_of(self.model, observations) if wants_values else None
        shape = np.shape(query.actions) if is_continuous(query) else (-1,)
        return _Opinion(np.asarray(actions).reshape(shape), values)

    def _gaps(self, query: Query, opinion: _Opinion) -> np.ndarray:
        """(T,) how far the agent's action vectors are from the oracle's, in tolerances (> 1: a disagreement)."""
        tolerance = self.tolerance if self.tolerance is not None else getattr(self.model, "action_tolerance", None)
        if tolerance is None:
            raise ValueError(
                f"OracleLabeler needs a tolerance for continuous actions: pass tolerance=..., {type(self.model).__name__} "
                "has no action_tolerance"
            )
        difference = np.abs(opinion.actions.astype(np.float64) - np.asarray(query.actions, dtype=np.float64))
        gaps = difference / np.broadcast_to(np.asarray(tolerance, dtype=np.float64), difference.shape[1:])
        return gaps.reshape(len(query), -1).max(axis=1)

    def _correct(self, query: Query, opinion: _Opinion) -> Correction:
        oracle_actions = opinion.actions
        if is_continuous(query):
            gaps = self._gaps(query, opinion)
            wrong = np.flatnonzero(gaps > 1.0)
            if self.correct_by == "q_diff":
                wrong = wrong[np.argsort(-gaps[wrong], kind="stable")]
            chosen = wrong[: self.corrections_per_segment]
            return Correction({int(step): oracle_actions[step].copy() for step in sorted(chosen)})
        wrong = np.flatnonzero(oracle_actions != query.actions)
        if self.correct_by == "q_diff" and opinion.values is not None:
            steps = np.arange(len(query))
            q_diff = opinion.values[steps, oracle_actions] - opinion.values[steps, query.actions]
            wrong = wrong[q_diff[wrong] > 0]
            wrong = wrong[np.argsort(-q_diff[wrong], kind="stable")]
        chosen = wrong[: self.corrections_per_segment]
        return Correction({int(step): int(oracle_actions[step]) for step in sorted(chosen)})

    @property
    def name(self) -> str:
        return f"OracleLabeler({type(self.model).__name__})"


def query_key(query: Query) -> tuple[int, int, int]:
    """(iteration, segment_index, env_index): identifies a query of a run."""
    return (query.iteration, query.segment_index, query.env_index)


def same_states(a: Query, b: Query) -> bool:
    """Whether two queries show the same states (the oracle's opinion of one holds for the other)."""
    if a is b:
        return True
    if query_key(a) != query_key(b) or len(a) != len(b):
        return False
    if isinstance(a.observations, dict) or isinstance(b.observations, dict):
        if not (isinstance(a.observations, dict) and isinstance(b.observations, dict)):
            return False
        if a.observations.keys() != b.observations.keys():
            return False
        return all(np.array_equal(a.observations[k], b.observations[k]) for k in a.observations)
    return bool(np.array_equal(a.observations, b.observations))
