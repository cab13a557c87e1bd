"""Interaction network + bi-LSTM (the paper's [8], IN-biLSTM), reimplemented from its description.

An interaction network computes the effect of each neighbour on each node with a relation MLP
over (receiver, sender, receiver - sender) for both directions of every chain edge; a node MLP
combines each node's state, its summed effects and the command into a node embedding; a bi-LSTM
along the chain then propagates these embeddings, and a shared linear layer predicts each node's
next state. Single-step input (M = 1).

Our choices: relation and node MLPs of two 128-unit layers (ReLU), a 2-layer bi-LSTM of 168 units
per direction, which lands near the paper's 1.16 M parameters.
"""

from __future__ import annotations

import torch
from torch import nn

from dloshape.models.base import N_COMMANDS, DynamicsModel, ModelSpec
from dloshape.models.chain_bilstm import require_single_step

__all__ = ["INBiLSTM"]


def _mlp(inp: int, width: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inp, width), nn.ReLU(), nn.Linear(width, width), nn.ReLU())


class INBiLSTM(DynamicsModel):
    """Relation MLP on edges -> node MLP -> bi-LSTM over nodes -> Linear(2H, D)."""

    defaults = {"hidden": 168, "layers": 2}
    effect = 128

    def __init__(self, spec: ModelSpec):
        require_single_step(spec)
        super().__init__(spec)
        hidden = spec.hidden or self.defaults["hidden"]
        layers = spec.layers or self.defaults["layers"]
        d = spec.dim
        self.relation = _mlp(3 * d, self.effect)
        self.node = _mlp(d + self.effect + N_COMMANDS, self.effect)
        self.lstm = nn.LSTM(self.effect, hidden, num_layers=layers, bidirectional=True, batch_first=True)
        self.head = nn.Linear(2 * hidden, d)

    def core(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        x = states[:, -1]  # (B, N, D)
        left, right = x[:, :-1], x[:, 1:]  # the N - 1 edges
        # Effects on the right node of each edge (sender = left) and on the left node (sender = right).
        on_right = self.relation(torch.cat([right, left, right - left], dim=-1))  # (B, N-1, E)
        on_left = self.relation(torch.cat([left, right, left - right], dim=-1))
        effects = torch.zeros(x.shape[0], x.shape[1], self.effect, dtype=x.dtype, device=x.device)
        effects = effects + nn.functional.pad(on_right, (0, 0, 1, 0)) + nn.functional.pad(on_left, (0, 0, 0, 1))
        u = commands[:, -1, None, :].expand(-1, x.shape[1], -1)
        embedding = self.node(torch.cat([x, effects, u], dim=-1))  # (B, N, E)
        y, _ = self.lstm(embedding)
        return self.head(y)
