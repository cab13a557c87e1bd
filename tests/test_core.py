"""The shared vocabulary: the command layout."""

from __future__ import annotations

import numpy as np
import pytest

from dloshape.core import JOINTS_PER_ARM, N_JOINTS, split_arms


def test_split_arms_keeps_leading_axes_and_joins_back() -> None:
    u = np.arange(3 * N_JOINTS, dtype=float).reshape(3, N_JOINTS)
    left, right = split_arms(u)
    assert left.shape == right.shape == (3, JOINTS_PER_ARM)
    np.testing.assert_array_equal(np.concatenate([left, right], axis=-1), u)
    assert left[0, 0] == 0 and right[0, 0] == JOINTS_PER_ARM


@pytest.mark.parametrize("bad", [np.float64(0.3), np.zeros(11), np.zeros((2, 13))])
def test_split_arms_refuses_other_layouts(bad: np.ndarray) -> None:
    with pytest.raises(ValueError, match="expected 12 joint values"):
        split_arms(bad)
