"""The continuous-action losses and fit diagnostics, by hand on tiny tensors."""

import numpy as np
import pytest
import torch as th
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from sb3_icopro.common.diagnostics import action_label_fit, disagreement_share
from sb3_icopro.common.losses import (
    action_distance,
    actor_label_loss,
    critic_margin_loss,
    proxy_value_loss,
    unsquashed_label_loss,
)


def test_action_distance_by_hand():
    actions = th.tensor([[0.0, 0.0], [1.0, -1.0], [0.3, 0.3]])
    other = th.tensor([[0.5, -0.2], [-1.0, -1.0], [0.3, 0.3]])
    # Half the largest coordinate difference: 0.5 / 2, 2 / 2 (opposite faces), 0.
    assert th.allclose(action_distance(actions, other), th.tensor([0.25, 1.0, 0.0]))


def test_actor_label_loss_by_hand():
    actions = th.tensor([[0.5, 0.0], [0.0, -1.0]])
    labels = th.tensor([[0.0, 0.0], [1.0, 1.0]])
    # Squared errors summed over dimensions: 0.25 and 1 + 4 = 5.
    assert th.isclose(actor_label_loss(actions, labels), th.tensor((0.25 + 5.0) / 2))
    assert th.isclose(actor_label_loss(actions, labels, weights=th.tensor([2.0, 0.0])), th.tensor(2 * 0.25 / 2))
    assert actor_label_loss(labels, labels) == 0


def test_unsquashed_label_loss_by_hand():
    labels = th.tensor([[0.0, 1.0], [float(np.tanh(0.5)), -1.0]])
    means = th.tensor([[1.0, 0.0], [0.5, -3.0]])
    # Targets atanh(clip(label, -0.99, 0.99)): (0, 2.6467) and (0.5, -2.6467).
    bound_target = float(np.arctanh(0.99))
    first, second = float(1.0 + bound_target**2), float((3.0 - bound_target) ** 2)
    assert th.isclose(unsquashed_label_loss(means, labels), th.tensor((first + second) / 2), atol=1e-5)
    assert th.isclose(unsquashed_label_loss(means, labels, weights=th.tensor([0.0, 2.0])), th.tensor(second), atol=1e-5)


def test_label_losses_weigh_each_action_dimension_by_hand():
    actions = th.tensor([[0.5, 0.0], [0.0, -1.0]])
    labels = th.tensor([[0.0, 0.0], [1.0, 1.0]])
    dimension_weights = th.tensor([2.0, 0.5])
    # Squared errors (0.25, 0) and (1, 4), weighted 2 and 0.5: 0.5 and 2 + 2 = 4.
    assert th.isclose(actor_label_loss(actions, labels, dimension_weights=dimension_weights), th.tensor((0.5 + 4.0) / 2))
    both = actor_label_loss(actions, labels, weights=th.tensor([0.0, 3.0]), dimension_weights=dimension_weights)
    assert th.isclose(both, th.tensor(3 * 4.0 / 2))
    means = th.tensor([[1.0, 0.0], [0.0, 0.0]])
    targets = th.tensor([[0.0, 0.0], [0.0, float(np.tanh(1.0))]])  # atanh: (0, 0) and (0, 1)
    # Unsquashed errors (1, 0) and (0, 1), weighted 2 and 0.5.
    unsquashed = unsquashed_label_loss(means, targets, dimension_weights=dimension_weights)
    assert th.isclose(unsquashed, th.tensor((2.0 + 0.5) / 2), atol=1e-5)
    assert th.isclose(
        unsquashed_label_loss(means, targets, dimension_weights=th.ones(2)), unsquashed_label_loss(means, targets)
    )


def test_unsquashed_label_loss_keeps_its_gradient_where_the_actor_saturates():
    # An actor saturated at the upper bound (mean 6: tanh' = 2.5e-5) that should give -1: the squashed error's
    # gradient has all but vanished; the unsquashed one pulls with the full distance.
    means = th.tensor([[6.0]], requires_grad=True)
    labels = th.tensor([[-1.0]])
    actor_label_loss(th.tanh(means), labels).backward()
    assert means.grad is not None
    squashed_gradient = means.grad.abs().item()
    means.grad = None
    unsquashed_label_loss(means, labels).backward()
    assert squashed_gradient < 1e-3 < 1.0 < means.grad.abs().item()


def test_critic_margin_loss_by_hand():
    margins = th.tensor([0.2, 0.5])
    # Critic 1: max(0, 0.5 + 0.2 - 1) = 0 and max(0, 0.2 + 0.5 - 0) = 0.7 -> 0.35.
    # Critic 2: max(0, 0 + 0.2 - 0.1) = 0.1 and max(0, 0 + 0.5 - 1) = 0 -> 0.05.
    q_labels = [th.tensor([[1.0], [0.0]]), th.tensor([[0.1], [1.0]])]
    q_rejected = [th.tensor([[0.5], [0.2]]), th.tensor([[0.0], [0.0]])]
    assert th.isclose(critic_margin_loss(q_labels, q_rejected, margins), th.tensor((0.35 + 0.05) / 2))
    weighted = critic_margin_loss(q_labels, q_rejected, margins, weights=th.tensor([1.0, 2.0]))
    assert th.isclose(weighted, th.tensor(((0 + 2 * 0.7) / 2 + (0.1 + 0) / 2) / 2))
    # A zero margin (an "all good" label) asks for nothing where the label already ties.
    assert critic_margin_loss([th.zeros(2, 1)], [th.zeros(2, 1)], th.zeros(2)) == 0
    with pytest.raises(ValueError, match="per critic"):
        critic_margin_loss(q_labels, q_rejected[:1], margins)


def test_proxy_value_loss_by_hand():
    q_label = th.tensor([0.5, 1.0])
    q_agent = th.tensor([2.0, 0.3])
    rejected = th.tensor([1.0, 0.0])  # the second is an "all good" label: its agent action is not pushed
    assert th.isclose(proxy_value_loss(q_label, q_agent, rejected), th.tensor(((0.5 - 1) ** 2 + (2.0 + 1) ** 2 + 0) / 2))


def test_action_label_fit_by_hand():
    fit = action_label_fit(
        distance_to_label=np.array([0.1, 0.4, 0.02, 0.2]),
        distance_to_agent=np.array([0.3, 0.2, 0.02, 0.2]),
        is_correction=np.array([True, True, False, False]),
        tolerance=0.05,
        q_margins=np.array([1.0, -0.5, 7.0, 7.0]),
    )
    # Corrections: closer to the label (yes), farther (no); "all good": within tolerance (yes), outside (no).
    assert fit.agreement == 0.5 and fit.agreement_corrections == 0.5 and fit.agreement_all_good == 0.5
    assert fit.margin_corrections == pytest.approx(0.25)
    assert set(fit.as_dict("finetune")) == {
        "finetune_agreement",
        "finetune_agreement_corrections",
        "finetune_agreement_all_good",
        "finetune_margin_corrections",
    }


def test_disagreement_share_with_a_tolerance():
    def far(agent, own):
        return np.abs(np.asarray(agent) - np.asarray(own)).reshape(len(agent), -1).max(axis=1) > 0.1

    agent = [np.array([[0.0], [1.0]]), np.array([[0.5]])]
    own = [np.array([[0.05], [0.0]]), None]
    assert disagreement_share(agent, own, differ=far) == 0.5
    assert disagreement_share([np.array([0, 1])], [np.array([0, 0])]) == 0.5  # discrete: exact equality


@settings(max_examples=200, deadline=None)
@given(
    q=arrays(np.float32, st.tuples(st.integers(2, 2), st.integers(1, 8)), elements=st.floats(-50, 50, width=32)),
    margin=st.floats(0.0, 5.0),
)
def test_critic_margin_loss_nonnegative_and_zero_iff_the_label_wins(q, margin):
    q_label, q_rejected = th.as_tensor(q[0]), th.as_tensor(q[1])
    loss = critic_margin_loss([q_label], [q_rejected], th.full_like(q_label, margin)).item()
    gap = q[0] - q[1]
    assert loss >= 0
    if np.all(gap >= margin + 1e-3):
        assert loss == 0
    if np.any(gap < margin - 1e-3):
        assert loss > 0
