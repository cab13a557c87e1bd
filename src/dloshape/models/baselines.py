"""The predictors a learned dynamics model is compared against first, behind the model interface.

Glossary: B batch, M history, N nodes, D per-node state size, A = 12, F ridge features.

* :class:`Persistence` ("no motion"): X_k = X_{k-1}.
* :class:`ConstantVelocity`: X_k = X_{k-1} + (X_{k-1} - X_{k-2}) (M = 2).
* :class:`LinearAutoregressive` (ridge): the normalised change X_k - X_{k-1} as an affine function
  of the last state X_{k-1}, the M - 1 changes within the window and the M commands — the very
  inputs a learned model with history M sees — fitted in closed form on the training windows.

Each is a :class:`~dloshape.models.base.DynamicsModel`, so evaluation (recursive rollouts, latency,
FLOPs) scores them exactly as it scores a trained checkpoint. They are fitted, not trained: they are
kept out of the model registry (and so out of ``dloshape train``); :func:`fit_baseline` makes one.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import nn

from dloshape.errors import ConfigError
from dloshape.models.base import N_COMMANDS, DynamicsModel, ModelSpec, Normalization

__all__ = ["BASELINES", "RIDGE_ALPHA", "ConstantVelocity", "LinearAutoregressive", "Persistence", "baseline_spec",
           "fit_baseline"]

# Ridge penalty on standardised features, per training window: a numerical guard for the nearly
# collinear directions (neighbouring nodes move together), small enough to leave the least-squares
# fit as it is (1e-3 already shrinks an exactly linear system's 10-step rollout error from 1e-5 to
# 0.9 cm in tests/models/test_baselines.py's system; 1e-6 leaves 0.003 cm); with >= 1e4 windows for
# <= 600 features the fit needs no more regularisation than that.
RIDGE_ALPHA = 1e-6


class Persistence(DynamicsModel):
    """"No motion": the next state is the last one (identity normalisation, so exactly)."""

    def core(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        return torch.zeros_like(states[:, -1])


class ConstantVelocity(DynamicsModel):
    """The last change of state repeated: X_k = 2 X_{k-1} - X_{k-2} (needs M >= 2)."""

    def __init__(self, spec: ModelSpec):
        if spec.history < 2:
            raise ConfigError(f"constant velocity needs a history of at least 2 steps, got {spec.history}")
        super().__init__(spec)

    def core(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        # Identity normalisation: the inputs are physical states, the output the physical change.
        return states[:, -1] - states[:, -2]


class LinearAutoregressive(DynamicsModel):
    """Ridge regression of the normalised change on [X_{k-1}, the M - 1 changes, U_{k-M..k-1}].

    ``self.head`` is the fitted affine map (F -> N*D), F = N*D*M + A*M, so online learning and FLOP
    counting see it as they see a network's last layer.
    """

    def __init__(self, spec: ModelSpec):
        super().__init__(spec)
        n_features = spec.nodes * spec.dim * spec.history + N_COMMANDS * spec.history
        self.head = nn.Linear(n_features, spec.nodes * spec.dim)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    def features(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        """Normalised ``states (B, M, N, D)``, ``commands (B, M, A)`` -> ``(B, F)``."""
        b = states.shape[0]
        parts = [states[:, -1].reshape(b, -1)]
        if states.shape[1] > 1:
            # Changes on the change scale (std 1), not the state scale, where they would be tiny.
            changes = (states[:, 1:] - states[:, :-1]) * (self.state_std / self.delta_std)
            parts.append(changes.reshape(b, -1))
        parts.append(commands.reshape(b, -1))
        return torch.cat(parts, dim=1)

    def core(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(states, commands)).reshape(-1, self.spec.nodes, self.spec.dim)

    @torch.no_grad()
    def fit(self, batches: Iterable[dict[str, torch.Tensor]], alpha: float = RIDGE_ALPHA) -> int:
        """Least squares with an L2 penalty ``alpha`` on the standardised features, the bias free.

        ``batches``: dicts of ``states (B, M, N, D)``, ``commands (B, >=M, A)``, ``targets (B, >=1, N, D)``
        in physical units (a :class:`~dloshape.data.windows.WindowDataset`'s batches); the
        normalisation must be set first. Accumulates X^T X in float64, so memory does not grow with
        the data. Returns the number of windows fitted.

        Raises:
            ConfigError: ``alpha`` < 0, or no windows.
        """
        if not alpha >= 0:
            raise ConfigError(f"the ridge penalty must be >= 0, got {alpha}")
        n_feat, n_out = self.head.in_features, self.head.out_features
        gram = torch.zeros(n_feat, n_feat, dtype=torch.float64)
        cross = torch.zeros(n_feat, n_out, dtype=torch.float64)
        sum_x = torch.zeros(n_feat, dtype=torch.float64)
        sum_y = torch.zeros(n_out, dtype=torch.float64)
        count = 0
        m = self.spec.history
        for batch in batches:
            s, u, y = batch["states"], batch["commands"], batch["targets"]
            xs = (s - self.state_mean) / self.state_std
            us = (u[:, :m] - self.command_mean) / self.command_std
            x = self.features(xs, us).double()
            t = self.target_delta(s, y[:, 0]).reshape(len(s), -1).double()
            gram += x.T @ x
            cross += x.T @ t
            sum_x += x.sum(0)
            sum_y += t.sum(0)
            count += len(s)
        if count == 0:
            raise ConfigError("the ridge model needs at least one training window")
        mean_x, mean_y = sum_x / count, sum_y / count
        gram_c = gram - count * torch.outer(mean_x, mean_x)  # centred: the bias is not penalised
        cross_c = cross - count * torch.outer(mean_x, mean_y)
        scale = (gram_c.diagonal().clamp_min(0) / count).sqrt().clamp_min(1e-12)  # feature std
        lhs = gram_c / torch.outer(scale, scale) + count * alpha * torch.eye(n_feat, dtype=torch.float64)
        w_std = torch.linalg.solve(lhs, cross_c / scale[:, None])  # (F, N*D), on standardised features
        weight = w_std / scale[:, None]
        self.head.weight.copy_(weight.T.float())
        self.head.bias.copy_((mean_y - mean_x @ weight).float())
        return count


BASELINES: dict[str, type[DynamicsModel]] = {
    "persistence": Persistence,
    "constant-velocity": ConstantVelocity,
    "ridge": LinearAutoregressive,
}
# The history each baseline takes when none is given: the least it needs.
_DEFAULT_HISTORY = {"persistence": 1, "constant-velocity": 2, "ridge": 1}


def baseline_spec(name: str, state: str = "pos", history: int | None = None, nodes: int = 24) -> ModelSpec:
    """The spec of baseline ``name`` (its own least history when ``history`` is None)."""
    if name not in BASELINES:
        raise ConfigError(f"unknown baseline {name!r}; choose one of {', '.join(BASELINES)}")
    return ModelSpec(name, state, history or _DEFAULT_HISTORY[name], nodes)


def fit_baseline(spec: ModelSpec, batches: Iterable[dict[str, torch.Tensor]] | None = None,
                 normalization: Normalization | None = None, alpha: float = RIDGE_ALPHA) -> DynamicsModel:
    """Baseline ``spec.model`` ready to predict; the ridge model is fitted on ``batches`` with the
    training set's ``normalization`` (both required for it, ignored by the others)."""
    if spec.model not in BASELINES:
        raise ConfigError(f"unknown baseline {spec.model!r}; choose one of {', '.join(BASELINES)}")
    model = BASELINES[spec.model](spec)
    if isinstance(model, LinearAutoregressive):
        if batches is None or normalization is None:
            raise ConfigError("the ridge baseline is fitted: give it the training windows and their normalisation")
        model.set_normalization(normalization)
        model.fit(batches, alpha)
    return model.eval()
