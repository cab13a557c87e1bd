"""The costs the MPC scores its candidates with (``dloshape.control.cost``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dloshape.control.cost import end_span, mpc_cost, shape_rmse


def test_shape_rmse_is_root_mean_of_squared_node_distances() -> None:
    target = torch.zeros(4, 3)
    pos = torch.tensor([[3.0, 4.0, 0.0], [0, 0, 0], [0, 0, 0], [0, 0, 0]])  # one node 5 m off
    assert float(shape_rmse(pos, target)) == pytest.approx(np.sqrt(25 / 4))


def test_stretch_penalty_is_added_once() -> None:
    target = torch.zeros(2, 3)
    preds = torch.zeros(2, 3, 2, 3)
    preds[1, :, 1, 0] = 1.0  # candidate 1: nodes 1 m apart at every step
    cost = mpc_cost(preds, target, stretch_threshold=0.9, stretch_penalty=10.0)
    assert float(cost[0]) == 0.0
    assert float(cost[1]) == pytest.approx(3 * np.sqrt(0.5) + 10.0)


def test_end_span_is_the_distance_between_the_end_nodes() -> None:
    pos = torch.zeros(2, 4, 3)
    pos[1, -1] = torch.tensor([3.0, 4.0, 0.0])
    assert end_span(pos).tolist() == [0.0, 5.0]


def test_the_costs_take_numpy_arrays_as_they_take_tensors() -> None:
    g = torch.Generator().manual_seed(0)
    preds, target = torch.randn(7, 3, 5, 6, generator=g), torch.randn(5, 3, generator=g)
    span = end_span(preds)
    expected = mpc_cost(preds, target, 3.0, 1.0, span)
    assert 0 < int((span >= 3.0).any(-1).sum()) < 7  # some candidates pay the penalty, some do not
    got = mpc_cost(preds.numpy(), target.numpy(), 3.0, 1.0, end_span(preds.numpy()))
    assert isinstance(got, np.ndarray)
    np.testing.assert_allclose(got, expected.numpy(), rtol=1e-6)
    np.testing.assert_allclose(end_span(preds.numpy()), span.numpy(), rtol=1e-6)
    np.testing.assert_allclose(shape_rmse(preds.numpy(), target.numpy()), shape_rmse(preds, target).numpy(),
                               rtol=1e-6)
