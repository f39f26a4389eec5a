"""The losses ICoPro and its baselines combine: pure functions on tensors."""

from __future__ import annotations

from collections.abc import Sequence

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


VALUE_RESCALING_EPS = 1e-3
"""The epsilon of the value rescaling ``h`` (Pohlen et al. 2018, "Observe and Look Further", as in R2D2)."""


def value_rescale(values: th.Tensor, eps: float = VALUE_RESCALING_EPS) -> th.Tensor:
    """``h(x) = sign(x) (sqrt(|x| + 1) - 1) + eps x``: squashes returns so that large and small ones share a scale."""
    return th.sign(values) * (th.sqrt(values.abs() + 1) - 1) + eps * values


def inverse_value_rescale(values: th.Tensor, eps: float = VALUE_RESCALING_EPS) -> th.Tensor:
    """The inverse of :func:`value_rescale`: a rescaled value back in units of return."""
    root = (th.sqrt(1 + 4 * eps * (values.abs() + 1 + eps)) - 1) / (2 * eps)
    return th.sign(values) * (root**2 - 1)


def td_targets(
    next_q_values_target: th.Tensor, samples: ReplayBufferSamples, gamma: float, value_rescaling: bool = False
) -> th.Tensor:
    """``r + discount * (1 - done) * max_a Q_target(s', a)``, shape (N, 1); n-step samples carry their discounts.

    With ``value_rescaling`` the Q-values are rescaled returns (:func:`value_rescale`): the target is
    ``h(r + discount * (1 - done) * h^-1(max_a Q_target(s', a)))``, the transformed Bellman operator of Ape-X DQfD.
    """
    discounts = samples.discounts if samples.discounts is not None else gamma
    next_values = next_q_values_target.max(dim=1, keepdim=True).values
    if value_rescaling:
        next_values = inverse_value_rescale(next_values)
    targets = samples.rewards + (1 - samples.dones) * discounts * next_values
    return value_rescale(targets) if value_rescaling else targets


def td_loss(q_taken: th.Tensor, target: th.Tensor) -> th.Tensor:
    """Huber TD loss, as in SB3's DQN."""
    return F.smooth_l1_loss(q_taken, target)


def proxy_value_loss(q_label: th.Tensor, q_agent: th.Tensor, rejected: th.Tensor) -> th.Tensor:
    """PVP's proxy-value loss: the label's value is pushed to +1, the rejected agent action's to -1.

    :param q_label: (N,) Q(s, a^L) of the labeled states
    :param q_agent: (N,) Q(s, a) of the agent's action there
    :param rejected: (N,) whether the agent's action was rejected (a correction); elsewhere (an "all good" label, or
        an unknown agent action) its value is not pushed
    :return: mean over the batch of (Q(s, a^L) - 1)^2 + rejected * (Q(s, a) + 1)^2
    """
    positive = F.mse_loss(q_label, th.ones_like(q_label), reduction="none")
    negative = F.mse_loss(q_agent, -th.ones_like(q_agent), reduction="none") * rejected
    return (positive + negative).mean()


# Continuous actions (ICoProSAC, PVPTD3). Actions here are scaled to [-1, 1], as SB3's actors and buffers hold them.


def action_distance(actions: th.Tensor, other: th.Tensor) -> th.Tensor:
    """How far apart two batches of scaled actions are: half their largest coordinate difference, in [0, 1].

    0 for equal actions, 1 for opposite corners of the action box; a share of the action range, whatever the
    number of action dimensions.

    :param actions: (N, action_dim) actions in [-1, 1]
    :param other: (N, action_dim) actions in [-1, 1]
    :return: (N,) distances
    """
    return 0.5 * (actions - other).abs().flatten(1).max(dim=1).values


def _weighted_mean(per_label: th.Tensor, weights: th.Tensor | None) -> th.Tensor:
    if weights is not None:
        per_label = per_label * weights.reshape(-1)
    return per_label.mean()


def _squared_error(difference: th.Tensor, dimension_weights: th.Tensor | None) -> th.Tensor:
    """(N,) the squared norm of each row of ``difference``, each action dimension weighted by ``dimension_weights``."""
    squares = difference.pow(2).flatten(1)
    return (squares if dimension_weights is None else squares * dimension_weights.reshape(1, -1)).sum(dim=1)


def actor_label_loss(
    actions: th.Tensor,
    label_actions: th.Tensor,
    weights: th.Tensor | None = None,
    dimension_weights: th.Tensor | None = None,
) -> th.Tensor:
    """Squared error between the actor's deterministic (squashed) actions and the labels, averaged over the batch.

    ``mean_i w_i * sum_d v_d (mu_d(s_i) - a_id)^2``. Chosen over the tanh-Gaussian's negative log-likelihood: it is
    bounded (at most 4 per dimension), its gradient does not blow up for labels on the bounds of the action box (where
    atanh is infinite), and it does not act on the policy's spread, which SAC's entropy term sets.

    :param actions: (N, action_dim) the actor's deterministic actions, scaled to [-1, 1]
    :param label_actions: (N, action_dim) the labels, scaled the same way
    :param weights: (N,) weight of each label's term; None: all 1
    :param dimension_weights: (action_dim,) weight ``v_d`` of each action dimension's error; None: all 1
    """
    return _weighted_mean(_squared_error(actions - label_actions, dimension_weights), weights)


def unsquashed_label_loss(
    mean_actions: th.Tensor,
    label_actions: th.Tensor,
    weights: th.Tensor | None = None,
    bound: float = 0.99,
    dimension_weights: th.Tensor | None = None,
) -> th.Tensor:
    """Squared error before the actor's tanh: ``mean_i w_i * sum_d v_d (u_d(s_i) - atanh(clip(a_id, -bound,
    bound)))^2``.

    The squashed error of :func:`actor_label_loss` has the gradient ``(tanh(u) - a) * (1 - tanh(u)^2)``, which
    vanishes where the actor saturates (as SAC on a proxy that pays for extreme actions drives it to); this one
    does not. Labels are clipped to ``bound`` so that those on the box's bounds have a finite target (``atanh(0.99)``
    is 2.65: the squashed action then lies within 0.005 of the range of the bound).

    :param mean_actions: (N, action_dim) the actor's Gaussian means, before the tanh
    :param label_actions: (N, action_dim) the labels, scaled to [-1, 1]
    :param weights: (N,) weight of each label's term; None: all 1
    :param bound: where labels are clipped, in (0, 1)
    :param dimension_weights: (action_dim,) weight ``v_d`` of each action dimension's error; None: all 1
    """
    targets = th.atanh(label_actions.clamp(-bound, bound))
    return _weighted_mean(_squared_error(mean_actions - targets, dimension_weights), weights)


def critic_margin_loss(
    q_labels: Sequence[th.Tensor],
    q_rejected: Sequence[th.Tensor],
    margins: th.Tensor,
    weights: th.Tensor | None = None,
) -> th.Tensor:
    """The large-margin loss for one rejected action per state: ``max(0, Q(s, a) + m - Q(s, a^L))``.

    Averaged over the batch, then over the critics (SAC and TD3 keep two). It is 0 exactly when every critic
    values the label above the rejected action by at least the state's margin.

    :param q_labels: per critic, (N, 1) or (N,) Q(s, a^L)
    :param q_rejected: per critic, Q(s, a) of the rejected action, same shape
    :param margins: (N,) the required gap of each state, in units of Q (0: no term for that state)
    :param weights: (N,) weight of each state's term; None: all 1
    """
    if len(q_labels) != len(q_rejected) or not q_labels:
        raise ValueError(f"One Q(s, a^L) and one Q(s, a) per critic: got {len(q_labels)} and {len(q_rejected)}")
    losses = [
        _weighted_mean(F.relu(rejected.reshape(-1) + margins.reshape(-1) - label.reshape(-1)), weights)
        for label, rejected in zip(q_labels, q_rejected, strict=True)
    ]
    return th.stack(losses).mean()
