"""Online residual learning (OL): after each applied command, one Adam step on the model's final
linear layer on the residual between the predicted and the measured next state.

The LSTM (everything but ``model.head``) stays frozen. The loss is the training loss (RMSE of
the normalised change of state) plus an L2 penalty pulling the head back towards its offline
weights. A NaN, or a residual far above the recent ones, restores the last good weights and says
so; ``reset()`` restores the offline weights at the start of each trial.
"""

from __future__ import annotations

import copy
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from dloshape.errors import ConfigError
from dloshape.models.base import DynamicsModel

__all__ = ["OnlineConfig", "OnlineLearner", "UpdateResult"]


@dataclass(frozen=True)
class OnlineConfig:
    """Attributes:
        lr: Adam learning rate (the paper's 5e-7).
        l2: Weight of the squared distance of the head from its offline weights.
        explode_ratio: A residual loss above this multiple of the median of the last ``window``
            losses counts as exploding.
        window: Length of that loss history.
    """

    lr: float = 5e-7
    l2: float = 1e-4
    explode_ratio: float = 20.0
    window: int = 50

    def __post_init__(self) -> None:
        if not self.lr > 0 or self.l2 < 0 or self.explode_ratio <= 1 or self.window < 1:
            raise ConfigError("OnlineConfig needs lr > 0, l2 >= 0, explode_ratio > 1 and window >= 1")


@dataclass
class UpdateResult:
    loss: float
    restored: bool
    reason: str | None = None


class OnlineLearner:
    """Adapts ``model.head`` in place, and refreshes the fast copies of its weights (``predictors``:
    anything with ``refresh(head_only=True)``, e.g. the MPC's compiled predictors) after each update."""

    def __init__(self, model: DynamicsModel, config: OnlineConfig | None = None,
                 device: str | torch.device | None = None, dtype: torch.dtype | None = None,
                 predictors: Sequence[Any] = ()):
        """``device``, ``dtype``: where the model is and its float type (default: its parameters'); the
        measurements are moved there. A model elsewhere is refused, not moved behind the caller's back."""
        from dloshape.runtime import check_device

        self.model = model
        self.predictors = tuple(p for p in predictors if hasattr(p, "refresh"))
        self.config = config or OnlineConfig()
        first = next(model.parameters())
        wanted = check_device(device) if device is not None else first.device
        if wanted.type == first.device.type and wanted.index is None:
            wanted = first.device  # "cuda" for a model on cuda:1 means cuda:1
        self.device = wanted
        self.dtype = dtype or first.dtype
        if first.device != self.device or first.dtype != self.dtype:
            raise ConfigError(f"the model is on {first.device} in {first.dtype}, not on {self.device} in {self.dtype}: "
                              f"move it first (model.to(device, dtype))")
        for name, p in model.named_parameters():
            p.requires_grad_(name.startswith("head."))
        self._offline = copy.deepcopy(model.head.state_dict())
        self._offline_params = [p.detach().clone() for p in model.head.parameters()]
        self.reset()

    def reset(self) -> None:
        """Back to the offline weights, with a fresh optimizer."""
        self.model.head.load_state_dict(self._offline)
        self._good = copy.deepcopy(self._offline)
        self.optimizer = torch.optim.Adam(self.model.head.parameters(), lr=self.config.lr)
        self._losses: deque[float] = deque(maxlen=self.config.window)
        self.restorations = 0

    def update(self, states: np.ndarray, commands: np.ndarray, measured: np.ndarray) -> UpdateResult:
        """One step on the residual of X_k predicted from ``states (M, N, D)``, ``commands (M, A)``
        against the measured ``X_k (N, D)``; the predictors then hold the new (or restored) head."""
        result = self._update(states, commands, measured)
        for predictor in self.predictors:  # a compiled path keeps its own copy of the head
            predictor.refresh(head_only=True)
        return result

    def _update(self, states: np.ndarray, commands: np.ndarray, measured: np.ndarray) -> UpdateResult:
        model = self.model
        s, u, y = (torch.as_tensor(np.asarray(a, dtype=np.float64), dtype=self.dtype, device=self.device)[None]
                   for a in (states, commands, measured))
        model.train()
        pred = model.normalized_delta(s, u)
        loss = (pred - model.target_delta(s, y)).pow(2).mean().sqrt()
        value = float(loss.detach())
        median = float(np.median(self._losses)) if len(self._losses) >= 5 else None
        if not np.isfinite(value) or (median is not None and value > self.config.explode_ratio * max(median, 1e-9)):
            model.eval()
            return self._restore("non-finite residual" if not np.isfinite(value) else "exploding residual", value)
        reg = sum((p - p0).pow(2).sum() for p, p0 in zip(model.head.parameters(), self._offline_params, strict=True))
        total = loss + self.config.l2 * reg
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        model.eval()
        if not all(torch.isfinite(p).all() for p in model.head.parameters()):
            return self._restore("non-finite weights", value)
        self._losses.append(value)
        self._good = copy.deepcopy(model.head.state_dict())
        return UpdateResult(value, False)

    def _restore(self, reason: str, value: float) -> UpdateResult:
        self.model.head.load_state_dict(self._good)
        self.optimizer = torch.optim.Adam(self.model.head.parameters(), lr=self.config.lr)
        self.restorations += 1
        return UpdateResult(value, True, reason)
