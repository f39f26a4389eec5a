import numpy as np
import torch as th
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from sb3_icopro.common.losses import large_margin_loss, td_targets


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
