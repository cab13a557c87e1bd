"""The MPC cost of Eq. (6)-(7): summed shape RMSE over the horizon plus the stretch penalty.

Glossary: P population, H horizon, N nodes, D state size (the first 3 entries are positions).
Each function is a handful of whole-array operations that take torch tensors and NumPy arrays
alike (the same operations in both): the MPC scores a population with them once per DE generation,
where each operation's fixed cost counts (a few microseconds in torch, about one in NumPy, which
the CPU fast path uses).
"""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np
import torch

__all__ = ["end_span", "mpc_cost", "settle_cost", "shape_rmse"]

Array = TypeVar("Array", torch.Tensor, np.ndarray)


def shape_rmse(positions: Array, target: Array) -> Array:
    """sqrt(mean over nodes of ||p_i - t_i||^2): ``positions (..., N, >=3)``, ``target (N, 3)`` -> ``(...)``."""
    d = positions[..., :3] - target
    return (d * d).sum((-2, -1)) ** 0.5 / math.sqrt(target.shape[-2])


def end_span(positions: Array) -> Array:
    """||x_1 - x_n||, the distance between the end nodes: ``positions (..., N, >=3)`` -> ``(...)``."""
    d = positions[..., 0, :3] - positions[..., -1, :3]
    return (d * d).sum(-1) ** 0.5


def mpc_cost(predictions: Array, target: Array, stretch_threshold: float,
             stretch_penalty: float, span: Array | None = None) -> Array:
    """Eq. (6)-(7) for a population of predicted trajectories (tensors or arrays, not mixed).

    Args:
        predictions: (P, H, N, D) predicted states X_hat_{k+1..k+H}.
        target: (N, 3) desired node positions X_d.
        stretch_threshold: d_L, metres: c_dist applies when ||x_1 - x_n|| >= d_L.
        stretch_penalty: lambda, added once when any predicted step reaches d_L.
        span: ``end_span(predictions)`` (P, H), where the caller has it already.

    Returns:
        (P,) costs.
    """
    tracking = shape_rmse(predictions, target).sum(-1)  # (P,)
    if span is None:
        span = end_span(predictions)
    stretched = (span >= stretch_threshold).any(-1)
    return tracking + stretch_penalty * stretched


def settle_cost(predictions: Array, target: Array, terminal_weight: float, velocity_weight: float) -> Array:
    """What a "move, then stop" plan leaves behind at the end of its horizon: ``terminal_weight``
    times the last predicted shape's RMSE to ``target`` (N, 3), plus ``velocity_weight`` times the
    RMS node displacement of the last predicted step (metres per control step: the swing the plan
    leaves in the cable). ``predictions (P, H, N, D)`` with H >= 2 -> ``(P,)``."""
    last = predictions[:, -1]
    cost = terminal_weight * shape_rmse(last, target)
    if velocity_weight:
        d = last[..., :3] - predictions[:, -2, :, :3]
        cost = cost + velocity_weight * ((d * d).sum((-2, -1)) / d.shape[-2]) ** 0.5
    return cost
