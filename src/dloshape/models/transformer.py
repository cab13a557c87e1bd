"""Transformer over node tokens (the paper's [10]), reimplemented from its description.

Each node's state is embedded as a token with a learned position embedding along the chain; the
command is embedded as one extra token; a Transformer encoder mixes them, and a shared linear layer
maps each node token to that node's next state. Single-step input (M = 1).

Our choices: 3 encoder layers, model width 256, 8 heads, feed-forward width 1024 (pre-norm,
GELU), which lands near the paper's 2.38 M parameters.
"""

from __future__ import annotations

import torch
from torch import nn

from dloshape.models.base import N_COMMANDS, DynamicsModel, ModelSpec
from dloshape.models.chain_bilstm import require_single_step

__all__ = ["NodeTransformer"]


class NodeTransformer(DynamicsModel):
    """[command token, N node tokens] -> TransformerEncoder -> Linear(width, D) per node."""

    defaults = {"hidden": 256, "layers": 3}
    heads = 8

    def __init__(self, spec: ModelSpec):
        require_single_step(spec)
        super().__init__(spec)
        width = spec.hidden or self.defaults["hidden"]
        layers = spec.layers or self.defaults["layers"]
        self.embed_state = nn.Linear(spec.dim, width)
        self.embed_command = nn.Linear(N_COMMANDS, width)
        self.position = nn.Parameter(torch.zeros(spec.nodes + 1, width))
        nn.init.normal_(self.position, std=0.02)
        layer = nn.TransformerEncoderLayer(width, self.heads, 4 * width, dropout=0.0, activation="gelu",
                                           batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(width)
        self.head = nn.Linear(width, spec.dim)

    def core(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        nodes = self.embed_state(states[:, -1])  # (B, N, W)
        command = self.embed_command(commands[:, -1])[:, None]  # (B, 1, W)
        tokens = torch.cat([command, nodes], dim=1) + self.position
        y = self.norm(self.encoder(tokens))
        return self.head(y[:, 1:])
