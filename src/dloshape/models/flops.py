"""FLOPs per sample: PyTorch's FLOP counter for matrix products, plus the LSTM's own count.

``torch.utils.flop_counter`` does not see inside ``nn.LSTM`` (a fused kernel), so each LSTM call is
counted analytically: per time step, direction and layer, the gate products cost
2 * 4H * (I_l + H) FLOPs (I_l: that layer's input size). Element-wise work (gates, norms,
activations) is not counted, as in the paper's figures (1.7 M for Type 2, m = 1).
"""

from __future__ import annotations

import itertools

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from dloshape.models.base import N_COMMANDS, DynamicsModel

__all__ = ["count_flops", "lstm_flops"]


def lstm_flops(lstm: nn.LSTM, batch: int, steps: int) -> int:
    """Analytic FLOPs of one ``nn.LSTM`` call on a (batch, steps, input) tensor."""
    directions = 2 if lstm.bidirectional else 1
    hidden = lstm.hidden_size
    total = 0
    for layer in range(lstm.num_layers):
        inp = lstm.input_size if layer == 0 else directions * hidden
        total += directions * steps * 2 * 4 * hidden * (inp + hidden)
    return batch * total


def count_flops(model: DynamicsModel) -> int:
    """FLOPs of one forward pass for a single sample."""
    spec = model.spec
    device = next(itertools.chain(model.parameters(), model.buffers())).device  # a baseline may have no weights
    states = torch.zeros(1, spec.history, spec.nodes, spec.dim, device=device)
    commands = torch.zeros(1, spec.history, N_COMMANDS, device=device)
    lstm_total = 0

    def hook(module: nn.Module, args: tuple[torch.Tensor, ...], _out: object) -> None:
        nonlocal lstm_total
        x = args[0]
        batch, steps = (x.shape[0], x.shape[1]) if module.batch_first else (x.shape[1], x.shape[0])
        lstm_total += lstm_flops(module, batch, steps)  # type: ignore[arg-type]

    handles = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, nn.LSTM)]
    was_training = model.training
    # In eval mode nn.TransformerEncoderLayer may take a fused kernel the FLOP counter cannot see
    # into; train mode (no dropout in our models) runs the same arithmetic through counted ops.
    model.train()
    try:
        with torch.no_grad(), FlopCounterMode(display=False) as counter:
            model(states, commands)
    finally:
        model.train(was_training)
        for h in handles:
            h.remove()
    return int(counter.get_total_flops()) + lstm_total
