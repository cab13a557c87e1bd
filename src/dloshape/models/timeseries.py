"""The proposed time-series bi-LSTM (paper §III-A).

Per time step the input is [X (N*D), U (A)]; a bidirectional LSTM runs over the M time steps;
its M outputs are concatenated into one fully connected layer that gives X_k (here: the change
X_k - X_{k-1}, normalised; see ``base``). Sim preset: 2 layers of 150 units per direction; real
preset: 3 layers of 128. This reproduces the parameter counts of the paper's Table I.
"""

from __future__ import annotations

import torch
from torch import nn

from dloshape.models.base import N_COMMANDS, DynamicsModel, ModelSpec

__all__ = ["TimeSeriesBiLSTM"]


class TimeSeriesBiLSTM(DynamicsModel):
    """bi-LSTM over time: (B, M, N*D + A) -> (B, M, 2H) -> Linear(M*2H, N*D)."""

    defaults = {"hidden": 150, "layers": 2}

    def __init__(self, spec: ModelSpec):
        super().__init__(spec)
        hidden = spec.hidden or self.defaults["hidden"]
        layers = spec.layers or self.defaults["layers"]
        self.hidden, self.layers = hidden, layers
        self.lstm = nn.LSTM(spec.nodes * spec.dim + N_COMMANDS, hidden, num_layers=layers, bidirectional=True,
                            batch_first=True)
        self.head = nn.Linear(spec.history * 2 * hidden, spec.nodes * spec.dim)

    def core(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        b, m = states.shape[:2]
        x = torch.cat([states.reshape(b, m, -1), commands], dim=-1)  # (B, M, N*D + A)
        y, _ = self.lstm(x)  # (B, M, 2H)
        return self.head(y.reshape(b, -1)).reshape(b, self.spec.nodes, self.spec.dim)
