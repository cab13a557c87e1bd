"""The MPC cost of Eq. (6)-(7): summed shape RMSE over the horizon plus the stretch penalty.

Glossary: P population, H horizon, N nodes, D state size (the first 3 entries are positions).
"""

from __future__ import annotations

import torch

__all__ = ["mpc_cost", "shape_rmse"]


def shape_rmse(positions: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """sqrt(mean over nodes of ||p_i - t_i||^2): ``positions (..., N, >=3)``, ``target (N, 3)`` -> ``(...)``."""
    return (positions[..., :3] - target).pow(2).sum(-1).mean(-1).sqrt()


def mpc_cost(predictions: torch.Tensor, target: torch.Tensor, stretch_threshold: float,
             stretch_penalty: float) -> torch.Tensor:
    """Eq. (6)-(7) for a population of predicted trajectories.

    Args:
        predictions: (P, H, N, D) predicted states X_hat_{k+1..k+H}.
        target: (N, 3) desired node positions X_d.
        stretch_threshold: d_L, metres: c_dist applies when ||x_1 - x_n|| >= d_L.
        stretch_penalty: lambda, added once when any predicted step reaches d_L.

    Returns:
        (P,) costs.
    """
    tracking = shape_rmse(predictions, target).sum(-1)  # (P,)
    span = (predictions[..., 0, :3] - predictions[..., -1, :3]).norm(dim=-1)  # (P, H)
    stretched = (span >= stretch_threshold).any(-1)
    return tracking + stretch_penalty * stretched.to(tracking.dtype)
