"""The spectral radius of a model's state Jacobian (``dloshape.control.stability``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dloshape.control.stability import spectral_radius
from tests.control.toys import small_model, straight_nodes


def test_spectral_radius_of_a_model_that_holds_its_state_is_one() -> None:
    model = small_model()
    with torch.no_grad():
        model.head.weight.zero_()
        model.head.bias.zero_()
    radius = spectral_radius(model, straight_nodes(6), np.zeros((3, 12)))
    np.testing.assert_allclose(radius, 1.0, atol=1e-6)  # f(X) = X_{k-1}: J = I


def test_spectral_radius_matches_finite_differences() -> None:
    model = small_model()
    x = straight_nodes(6).astype(np.float32)
    u = np.full(12, 0.1, np.float32)
    eps = 1e-3
    base = model(torch.tensor(x).expand(1, 2, 6, 3), torch.tensor(u).expand(1, 2, 12))[0].detach().numpy().ravel()
    jac = np.zeros((18, 18))
    for i in range(18):
        xp = x.ravel().copy()
        xp[i] += eps
        st = torch.tensor(xp.reshape(6, 3)).expand(1, 2, 6, 3)
        jac[:, i] = (model(st, torch.tensor(u).expand(1, 2, 12))[0].detach().numpy().ravel() - base) / eps
    expected = np.abs(np.linalg.eigvals(jac)).max()
    assert spectral_radius(model, x, u[None])[0] == pytest.approx(expected, rel=2e-2)
