"""The losses ICoPro and its baselines combine."""

from __future__ import annotations

import torch as th
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from torch.nn import functional as F


def large_margin_loss(
    q_values: th.Tensor, label_actions: th.Tensor, margin: float, weights: th.Tensor | None = None
) -> th.Tensor:
    """DQfD's large-margin classification loss, averaged over the batch.

    ``mean_i [ max_a (Q(s_i, a) + l(a_i, a)) - Q(s_i, a_i) ]`` with ``l(a_i, a) = margin`` for ``a != a_i`` and 0
    otherwise. It is >= 0, and 0 exactly when every label beats all other actions by at least ``margin``.

    :param q_values: (N, n_actions) Q-values of the labeled states
    :param label_actions: (N,) the label of each state
    :param margin: the required gap, in units of Q
    :param weights: (N,) weight of each state's term (``mean_i w_i * loss_i``); None: all 1
    """
    label_actions = label_actions.long().reshape(-1, 1)
    margins = th.full_like(q_values, margin).scatter(1, label_actions, 0.0)
    best_with_margin = (q_values + margins).max(dim=1).values
    per_label = best_with_margin - q_values.gather(1, label_actions).squeeze(1)
    if weights is not None:
        per_label = per_label * weights.reshape(-1)
    return per_label.mean()


def td_targets(next_q_values_target: th.Tensor, samples: ReplayBufferSamples, gamma: float) -> th.Tensor:
    """``r + discount * (1 - done) * max_a Q_target(s', a)``, shape (N, 1); n-step samples carry their discounts."""
    discounts = samples.discounts if samples.discounts is not None else gamma
    next_values = next_q_values_target.max(dim=1, keepdim=True).values
    return samples.rewards + (1 - samples.dones) * discounts * next_values


def td_loss(q_taken: th.Tensor, target: th.Tensor) -> th.Tensor:
    """Huber TD loss, as in SB3's DQN."""
    return F.smooth_l1_loss(q_taken, target)
