"""Whether the labels stick: how the greedy policy fits the labels, and what it does on the newest iteration.

ICoPro only helps when the corrections it is given change the greedy policy and keep changing it after TD on the
proxy reward has had its say. These measurements say whether they do; ICoPro and its baselines log them every
iteration under ``diagnostics/`` (see docs/icopro.md, "Diagnostics").
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from stable_baselines3.common.vec_env import VecNormalize

from sb3_icopro.common.batching import StateFunction, q_values_in_batches
from sb3_icopro.common.labeled_buffer import LabeledBuffer

QFunction = StateFunction


@dataclass(frozen=True)
class LabelFit:
    """How a Q-function's greedy policy fits the labels.

    :param agreement: share of labels whose action is the greedy action
    :param agreement_corrections: the same over corrections only (``nan`` without any)
    :param agreement_all_good: the same over "all good" labels only (``nan`` without any)
    :param margin: mean over labels of ``Q(s, a_label) - max_{a != a_label} Q(s, a)``: > 0 where the label wins
    :param margin_corrections: the same over corrections only (``nan`` without any)
    """

    agreement: float
    agreement_corrections: float
    agreement_all_good: float
    margin: float
    margin_corrections: float

    def as_dict(self, prefix: str = "label") -> dict[str, float]:
        """Log key -> value (``<prefix>_agreement``, ...), without the values that are ``nan`` (no labels of that kind).

        Keys stay within the 33 characters SB3's stdout logger shows after a section name with a prefix of up to 11.
        """
        values = {
            "agreement": self.agreement,
            "agreement_corrections": self.agreement_corrections,
            "agreement_all_good": self.agreement_all_good,
            "margin": self.margin,
            "margin_corrections": self.margin_corrections,
        }
        return {f"{prefix}_{key}": value for key, value in values.items() if not np.isnan(value)}


def _mean(values: np.ndarray) -> float:
    return float(values.mean()) if len(values) else float("nan")


def label_fit(
    q_function: QFunction, labels: LabeledBuffer, vec_normalize_env: VecNormalize | None = None, batch_size: int = 512
) -> LabelFit | None:
    """How the greedy policy of ``q_function`` fits every label held; ``None`` when there are none.

    :param q_function: observations -> (N, n_actions) Q-values (e.g. ``model.q_net``)
    :param labels: the labeled buffer
    :param vec_normalize_env: the VecNormalize wrapper whose statistics the network sees, if any
    :param batch_size: labels per forward pass
    """
    if len(labels) == 0:
        return None
    indices = np.arange(len(labels))
    observations, label_actions_tensor = labels.get(indices, vec_normalize_env)
    q_values = q_values_in_batches(q_function, observations, batch_size)
    label_actions = label_actions_tensor.cpu().numpy()
    rows = np.arange(len(indices))
    label_values = q_values[rows, label_actions]
    others = q_values.copy()
    others[rows, label_actions] = -np.inf
    margins = label_values - others.max(axis=1) if q_values.shape[1] > 1 else np.zeros(len(rows))
    agrees = q_values.argmax(axis=1) == label_actions
    is_correction = labels.is_correction[: len(labels)] == 1  # type: ignore[attr-defined]
    return LabelFit(
        agreement=_mean(agrees),
        agreement_corrections=_mean(agrees[is_correction]),
        agreement_all_good=_mean(agrees[~is_correction]),
        margin=_mean(margins),
        margin_corrections=_mean(margins[is_correction]),
    )


def action_label_fit(
    distance_to_label: np.ndarray,
    distance_to_agent: np.ndarray,
    is_correction: np.ndarray,
    tolerance: float,
    q_margins: np.ndarray | None = None,
) -> LabelFit:
    """How a continuous-action policy's deterministic actions fit the labels (the analogue of :func:`label_fit`).

    A correction agrees when the policy's action is closer to the label than to the agent's rejected action; an
    "all good" label (label = agent action) agrees when the policy's action lies within ``tolerance`` of it. The
    margin, over corrections only (an "all good" label has no rejected action), is ``Q(s, a^L) - Q(s, a_agent)``.

    :param distance_to_label: (N,) distance of the policy's action to each label (e.g.
        :func:`~sb3_icopro.common.losses.action_distance`)
    :param distance_to_agent: (N,) its distance to the agent's action there
    :param is_correction: (N,) True for a correction, False for an "all good" label
    :param tolerance: the largest distance at which an "all good" label counts as followed
    :param q_margins: (N,) ``Q(s, a^L) - Q(s, a_agent)`` per label, if known
    """
    is_correction = np.asarray(is_correction, dtype=bool)
    agrees = np.where(is_correction, distance_to_label < distance_to_agent, distance_to_label <= tolerance)
    margins = np.full(len(agrees), np.nan) if q_margins is None else np.asarray(q_margins, dtype=np.float64)
    return LabelFit(
        agreement=_mean(agrees),
        agreement_corrections=_mean(agrees[is_correction]),
        agreement_all_good=_mean(agrees[~is_correction]),
        margin=float("nan"),
        margin_corrections=_mean(margins[is_correction]),
    )


def action_shares(actions: np.ndarray, n_actions: int) -> np.ndarray:
    """(n_actions,) share of each action among ``actions``."""
    counts = np.bincount(np.asarray(actions, dtype=np.int64).reshape(-1), minlength=n_actions)[:n_actions]
    return counts / max(int(counts.sum()), 1)


def action_log_names(n_actions: int, action_names: Sequence[str] | None) -> list[str]:
    """Names usable in log keys: the env's action names (lower case, no spaces) or ``action_<i>``."""
    if action_names is None or len(action_names) != n_actions:
        return [f"action_{index}" for index in range(n_actions)]
    names = ["".join(c if c.isalnum() else "_" for c in str(name).lower()) for name in action_names]
    return [name or f"action_{index}" for index, name in enumerate(names)]


def _differ_exactly(agent: np.ndarray, own: np.ndarray) -> np.ndarray:
    return np.asarray(agent).reshape(-1) != np.asarray(own).reshape(-1)


def disagreement_share(
    agent_actions: Sequence[np.ndarray],
    labeler_actions: Sequence[np.ndarray | None],
    differ: Callable[[np.ndarray, np.ndarray], np.ndarray] = _differ_exactly,
) -> float | None:
    """Share of queried states where the labeler's own choice differs from the agent's; ``None`` if it never says.

    :param agent_actions: per query, the agent's actions
    :param labeler_actions: per query, the labeler's own actions there, or ``None`` where it cannot say
    :param differ: (agent, labeler) actions of one query -> per state, whether they differ (default: not equal,
        for discrete actions)
    """
    pairs = [(agent, own) for agent, own in zip(agent_actions, labeler_actions, strict=True) if own is not None]
    if not pairs:
        return None
    differs = np.concatenate([differ(agent, own) for agent, own in pairs])
    return float(differs.mean())
