"""Appendix: local stability of a target shape under the learned model (Eq. 9-10).

J(U) = sum_j df/dX_{k-j} evaluated at (X_d, ..., X_d, U, ..., U), and the target is locally
asymptotically stable when min over |U| <= epsilon of the spectral radius of J(U) is below 1
(discrete Hartman-Grobman). The minimisation uses the same differential evolution as the MPC;
the Jacobians of a whole DE population come from one reverse-mode pass per output (the samples
of a batch are independent, so the Jacobian of the batch sum holds each sample's own Jacobian).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dloshape.control.differential_evolution import DEConfig, differential_evolution
from dloshape.errors import ConfigError
from dloshape.models.base import N_COMMANDS, DynamicsModel

__all__ = ["StabilityResult", "spectral_radius", "target_stability"]


@dataclass
class StabilityResult:
    spectral_radius: float
    command: np.ndarray
    stable: bool


def spectral_radius(model: DynamicsModel, target_state: np.ndarray, commands: np.ndarray) -> np.ndarray:
    """Spectral radius of J(U) for each command ``(P, 12)`` at the target state ``(N, D)``."""
    spec = model.spec
    x = torch.as_tensor(np.asarray(target_state, dtype=np.float32))
    if tuple(x.shape) != (spec.nodes, spec.dim):
        raise ConfigError(f"target state must have shape ({spec.nodes}, {spec.dim}), got {tuple(x.shape)}")
    u = torch.as_tensor(np.asarray(commands, dtype=np.float32)).reshape(-1, N_COMMANDS)
    p, m = u.shape[0], spec.history
    states = x.expand(p, m, -1, -1).contiguous()
    cmds = u[:, None].expand(p, m, -1).contiguous()
    model.eval()

    def batch_sum(s: torch.Tensor) -> torch.Tensor:
        return model(s, cmds).sum(0).reshape(-1)

    jac = torch.autograd.functional.jacobian(batch_sum, states)  # (N*D, P, M, N, D)
    nd = spec.nodes * spec.dim
    j = jac.reshape(nd, p, m, nd).sum(2).permute(1, 0, 2)  # (P, N*D, N*D), summed over the history
    return torch.linalg.eigvals(j.double()).abs().max(-1).values.numpy()


def target_stability(model: DynamicsModel, target_state: np.ndarray, bound: float, de: DEConfig | None = None,
                     seed: int = 0) -> StabilityResult:
    """min over |U| <= bound of the spectral radius of J(U), and whether it is below 1.

    Raises:
        ConfigError: A bound outside (0, pi] rad/s (the joint-speed commands the MPC may send).
    """
    if not 0 < bound <= np.pi:  # NaN fails too
        raise ConfigError(f"bound must be in (0, pi] rad/s, got {bound}")
    de = de or DEConfig(population=16, generations=8)
    rng = np.random.default_rng(seed)
    lower, upper = np.full(N_COMMANDS, -bound), np.full(N_COMMANDS, bound)
    result = differential_evolution(lambda c: spectral_radius(model, target_state, c), lower, upper, de, rng,
                                    np.zeros((1, N_COMMANDS)))
    return StabilityResult(result.cost, result.x, result.cost < 1.0)
