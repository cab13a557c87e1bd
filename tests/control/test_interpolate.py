"""Resampling a cable's nodes to another count (``dloshape.control.interpolate``)."""

from __future__ import annotations

import numpy as np
import pytest

from dloshape.control.interpolate import interpolation_matrix, resample_nodes
from dloshape.errors import ConfigError
from tests.control.toys import straight_nodes


@pytest.mark.parametrize("method", ["index", "arclength"])
def test_interpolation_of_a_straight_cable(method: str) -> None:
    out = resample_nodes(straight_nodes(12), 24, method)
    assert out.shape == (24, 3)
    if method == "arclength":
        np.testing.assert_allclose(out, straight_nodes(24), atol=1e-12)  # exact for dloshape's node convention
    else:
        np.testing.assert_allclose(out[[0, -1]], straight_nodes(12)[[0, -1]], atol=1e-12)  # Eq. 8 keeps the end nodes
    np.testing.assert_allclose(interpolation_matrix(12, 24, method) @ straight_nodes(12), out, atol=1e-12)
    np.testing.assert_allclose(resample_nodes(straight_nodes(28), 28, method), straight_nodes(28))


def test_index_interpolation_is_eq8() -> None:
    x = np.arange(5, dtype=float)[:, None].repeat(3, 1)  # node values 0..4
    out = resample_nodes(x, 9, "index")
    np.testing.assert_allclose(out[:, 0], np.linspace(0, 4, 9))


def test_arclength_follows_uneven_spacing() -> None:
    x = np.array([[0.0, 0, 0], [0.1, 0, 0], [1.0, 0, 0]])  # the middle node is close to the first
    idx, arc = resample_nodes(x, 5, "index"), resample_nodes(x, 5, "arclength")
    assert idx[2, 0] == pytest.approx(0.1)  # index-based: the middle target node is the middle source node
    assert arc[2, 0] == pytest.approx(0.5, abs=0.05)  # arc length: halfway along the cable
    with pytest.raises(ConfigError, match="method"):
        resample_nodes(x, 5, "spline")
