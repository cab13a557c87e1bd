"""Small systems the control tests share: a straight cable's nodes and a tiny untrained model."""

from __future__ import annotations

import numpy as np
import torch

from dloshape.models import ModelSpec, build_model


def straight_nodes(n: int) -> np.ndarray:
    """The ``n`` nodes of a straight unit-length cable from the origin along (1, 2, 0), at dloshape's
    node positions ((j + 0.5) / n of the way along). Shape (n, 3)."""
    s = (np.arange(n) + 0.5) / n
    return np.stack([s, 2 * s, np.zeros(n)], axis=1)


def small_model() -> torch.nn.Module:
    """A seeded one-layer time-series model of 6 nodes over 2 past states, in eval mode."""
    torch.manual_seed(0)
    return build_model(ModelSpec("timeseries", "pos", 2, 6, hidden=8, layers=1)).eval()
