import numpy as np
import torch as th
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from sb3_icopro.common.losses import inverse_value_rescale, large_margin_loss, td_targets, value_rescale


def test_margin_loss_by_hand():
    q = th.tensor([[1.0, 2.0, 0.0], [3.0, 1.0, 2.95]])
    labels = th.tensor([0, 0])
    # Row 0: max(1+0, 2+0.1, 0+0.1) - 1 = 1.1 ; row 1: max(3, 1.1, 3.05) - 3 = 0.05
    assert th.isclose(large_margin_loss(q, labels, 0.1), th.tensor((1.1 + 0.05) / 2))


def test_weighted_margin_loss_by_hand():
    q = th.tensor([[1.0, 2.0, 0.0], [3.0, 1.0, 2.95]])
    # Per-state losses 1.1 and 0.05 (see above), weighted 0.5 and 1.5.
    loss = large_margin_loss(q, th.tensor([0, 0]), 0.1, weights=th.tensor([0.5, 1.5]))
    assert th.isclose(loss, th.tensor((0.5 * 1.1 + 1.5 * 0.05) / 2))


def test_margin_loss_zero_when_label_wins_by_margin():
    q = th.tensor([[5.0, 4.0, 4.5]])
    assert large_margin_loss(q, th.tensor([0]), 0.5) == 0
    assert large_margin_loss(q, th.tensor([0]), 0.6) > 0


q_arrays = arrays(np.float32, st.tuples(st.integers(1, 8), st.integers(2, 6)), elements=st.floats(-50, 50, width=32))


@settings(max_examples=200, deadline=None)
@given(q=q_arrays, margin=st.floats(0.0, 5.0), data=st.data())
def test_margin_loss_nonnegative_and_zero_iff_label_wins(q, margin, data):
    labels = data.draw(arrays(np.int64, q.shape[0], elements=st.integers(0, q.shape[1] - 1)))
    loss = large_margin_loss(th.as_tensor(q), th.as_tensor(labels), margin).item()
    assert loss >= -1e-6
    rows = np.arange(len(q))
    others = q.copy()
    others[rows, labels] = -np.inf
    gap = q[rows, labels] - others.max(axis=1)
    if np.all(gap >= margin + 1e-3):
        assert loss == 0
    if np.any(gap < margin - 1e-3):
        assert loss > 0


def test_td_targets_use_n_step_discounts_and_dones():
    next_q = th.tensor([[1.0, 3.0], [2.0, 0.0]])
    samples = ReplayBufferSamples(
        observations=th.zeros(2, 1),
        actions=th.zeros(2, 1),
        next_observations=th.zeros(2, 1),
        dones=th.tensor([[0.0], [1.0]]),
        rewards=th.tensor([[0.5], [1.0]]),
        discounts=th.tensor([[0.9], [0.9]]),
    )
    assert th.allclose(td_targets(next_q, samples, gamma=0.99), th.tensor([[0.5 + 0.9 * 3.0], [1.0]]))
    one_step = samples._replace(discounts=None)
    assert th.allclose(td_targets(next_q, one_step, gamma=0.5), th.tensor([[0.5 + 1.5], [1.0]]))


def test_value_rescale_by_hand():
    # h(3) = sqrt(4) - 1 + 0.003; h(-8) = -(sqrt(9) - 1) - 0.008; h(0) = 0
    values = th.tensor([3.0, -8.0, 0.0], dtype=th.float64)
    assert th.allclose(value_rescale(values), th.tensor([1.003, -2.008, 0.0], dtype=th.float64))


@settings(max_examples=200, deadline=None)
@given(st.floats(min_value=-1e4, max_value=1e4, allow_nan=False))
def test_inverse_value_rescale_inverts_it(value):
    x = th.tensor([value], dtype=th.float64)
    assert th.allclose(inverse_value_rescale(value_rescale(x)), x, rtol=1e-6, atol=1e-6)
    assert th.allclose(value_rescale(inverse_value_rescale(x / 100)), x / 100, rtol=1e-6, atol=1e-6)


def test_td_targets_with_value_rescaling_apply_the_transformed_bellman_operator():
    # Q-values are rescaled returns: the target is h(r + discount * h^-1(max Q')), 0 past a done.
    next_q = value_rescale(th.tensor([[1.0, 3.0], [2.0, 0.0]], dtype=th.float64))
    samples = ReplayBufferSamples(
        observations=th.zeros(2, 1),
        actions=th.zeros(2, 1),
        next_observations=th.zeros(2, 1),
        dones=th.tensor([[0.0], [1.0]], dtype=th.float64),
        rewards=th.tensor([[1.0], [1.0]], dtype=th.float64),
        discounts=None,
    )
    targets = td_targets(next_q, samples, gamma=0.5, value_rescaling=True)
    expected = th.tensor([[np.sqrt(3.5) - 1 + 2.5e-3], [np.sqrt(2.0) - 1 + 1e-3]], dtype=th.float64)
    assert th.allclose(targets, expected)
    # Without it, the same Q-values are read as raw returns.
    assert not th.allclose(td_targets(next_q, samples, gamma=0.5), expected)
