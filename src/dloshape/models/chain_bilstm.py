"""Chain-like bi-LSTM of Yan et al. 2020 (the paper's [6]), reimplemented from its description.

The LSTM runs along the cable's nodes instead of along time, mirroring a chain of masses and
springs: each node's token is its state and the command, the bi-LSTM propagates effects in both
directions, and a shared linear layer predicts each node's next state. Single-step input (M = 1).

Our choices (the papers do not fix them): 2 layers, 196 hidden units per direction, chosen so that
the Type 2 model has about the 1.26 M parameters the paper reports; the command enters every
node's token.
"""

from __future__ import annotations

import torch
from torch import nn

from dloshape.errors import ConfigError
from dloshape.models.base import N_COMMANDS, DynamicsModel, ModelSpec

__all__ = ["ChainBiLSTM"]


def require_single_step(spec: ModelSpec) -> None:
    if spec.history != 1:
        raise ConfigError(f"the chain-like model {spec.model!r} takes a single-step input (history 1), "
                          f"got history {spec.history}")


class ChainBiLSTM(DynamicsModel):
    """bi-LSTM over nodes: (B, N, D + A) -> (B, N, 2H) -> Linear(2H, D) per node."""

    defaults = {"hidden": 196, "layers": 2}

    def __init__(self, spec: ModelSpec):
        require_single_step(spec)
        super().__init__(spec)
        hidden = spec.hidden or self.defaults["hidden"]
        layers = spec.layers or self.defaults["layers"]
        self.lstm = nn.LSTM(spec.dim + N_COMMANDS, hidden, num_layers=layers, bidirectional=True, batch_first=True)
        self.head = nn.Linear(2 * hidden, spec.dim)

    def core(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        x = states[:, -1]  # (B, N, D)
        u = commands[:, -1, None, :].expand(-1, x.shape[1], -1)  # (B, N, A)
        y, _ = self.lstm(torch.cat([x, u], dim=-1))  # (B, N, 2H)
        return self.head(y)
