"""A trained model (or any object with ``predict``) used as a simulated labeler."""

from __future__ import annotations

import importlib
import pathlib
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
import torch as th

from sb3_icopro.experts.base import ScriptedExpert
from sb3_icopro.labelers.base import Correction, Labeler, Query


class Predictor(Protocol):
    """Anything with SB3's ``predict`` signature: an SB3 model, or a scripted expert."""

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = False
    ) -> tuple[np.ndarray, Any]: ...


def q_values_of(model: Any, observations: np.ndarray | dict[str, np.ndarray]) -> np.ndarray | None:
    """Expected Q-values (N, n_actions) of a value-based SB3 model, or ``None`` when it has none.

    DQN-family policies expose ``q_net``; QR-DQN's quantiles are averaged into expected values.
    """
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


class OracleLabeler(Labeler):
    """Corrects the agent with another policy's actions.

    With Q-values (DQN family), the states with the largest ``q_diff = Q(s, a_oracle) - Q(s, a_agent) > 0`` are
    corrected; without them, the earliest states where the oracle's action differs from the agent's.

    :param model: the oracle: an SB3 model, or any object with ``predict(obs, deterministic=True)``
    :param corrections_per_segment: how many states of a segment to correct at most (reference: 1);
        ``None`` corrects every state that needs it
    """

    def __init__(self, model: Predictor, corrections_per_segment: int | None = 1) -> None:
        if corrections_per_segment is not None and corrections_per_segment < 1:
            raise ValueError(f"corrections_per_segment must be >= 1 or None, got {corrections_per_segment}")
        self.model = model
        self.corrections_per_segment = corrections_per_segment

    @classmethod
    def from_checkpoint(
        cls,
        path: str | pathlib.Path,
        algo: str | type[Any] = "dqn",
        corrections_per_segment: int | None = 1,
        custom_objects: dict[str, Any] | None = None,
    ) -> OracleLabeler:
        """An oracle from a model saved by SB3 or sb3-contrib (``model.save(path)``), loaded on the CPU.

        The expert must be shown observations preprocessed exactly as during its training (same wrappers, frame
        stack, channel order, normalisation): queries carry the observations of the model being trained, so train
        the expert on the same environment factory, or the labels will be garbage without any error.

        :param path: the ``.zip`` checkpoint
        :param algo: the algorithm that saved it: a name such as ``"dqn"``, ``"qrdqn"``, ``"ppo"``,
            ``"recurrent_ppo"``, ``"icopro"`` (case, ``-`` and ``_`` ignored), or the class itself
        :param corrections_per_segment: see :class:`OracleLabeler`
        :param custom_objects: passed to the algorithm's ``load`` (e.g. to replace schedules saved by an older
            version)
        """
        path = pathlib.Path(path)
        if not path.exists() and not path.with_suffix(".zip").exists():
            raise FileNotFoundError(f"No model checkpoint at {path}")
        algo_class = algorithm_class(algo) if isinstance(algo, str) else algo
        model = algo_class.load(path, device="cpu", custom_objects=custom_objects)
        return cls(model, corrections_per_segment=corrections_per_segment)

    def label(self, queries: Sequence[Query]) -> list[Correction]:
        return [self._correct(query) for query in queries]

    def _correct(self, query: Query) -> Correction:
        if isinstance(self.model, ScriptedExpert):
            # Scripted experts may read the step's info (e.g. the emulator RAM).
            oracle_actions, _ = self.model.predict(query.observations, infos=query.infos)  # type: ignore[arg-type]
        else:
            oracle_actions, _ = self.model.predict(query.observations, deterministic=True)
        oracle_actions = np.asarray(oracle_actions).reshape(-1)
        wrong = np.flatnonzero(oracle_actions != query.actions)
        q_values = q_values_of(self.model, query.observations)
        if q_values is not None:
            steps = np.arange(len(query))
            q_diff = q_values[steps, oracle_actions] - q_values[steps, query.actions]
            wrong = wrong[q_diff[wrong] > 0]
            wrong = wrong[np.argsort(-q_diff[wrong], kind="stable")]
        chosen = wrong[: self.corrections_per_segment]
        return Correction({int(step): int(oracle_actions[step]) for step in sorted(chosen)})

    @property
    def name(self) -> str:
        return f"OracleLabeler({type(self.model).__name__})"
