"""What the MPC calls a model by: the :class:`Predictor` protocol, and the two predictors that run
a model through PyTorch (:class:`EagerPredictor` in the model's own precision, :class:`BF16Predictor`
on oneDNN's bfloat16 kernels). The native kernel's predictor is :mod:`dloshape.models.fast`'s."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch

from dloshape.errors import ConfigError
from dloshape.models.base import DynamicsModel

__all__ = ["BF16Predictor", "EagerPredictor", "Predictor", "bf16_supported"]


@runtime_checkable
class Predictor(Protocol):
    """What the MPC calls: the one-step prediction of a model, maybe compiled.

    ``predictor(states (B, M, N, D), commands (B, >=M, A))`` gives X_k (B, N, D), as the model does.
    ``refresh`` re-reads the model's weights after they change (``head_only``: only the last layer
    changed, as in online learning). ``threads`` is how many cores one call keeps busy.
    """

    threads: int

    def __call__(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor: ...

    def refresh(self, head_only: bool = False) -> None: ...


class EagerPredictor:
    """A model as a :class:`Predictor`, through its own PyTorch forward pass (reads live weights)."""

    threads = 1

    def __init__(self, model: DynamicsModel):
        self.model = model
        self.spec = model.spec

    def __call__(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return self.model(states, commands)

    def refresh(self, head_only: bool = False) -> None:
        """Nothing to do: the forward pass reads the model's weights as they are."""


def bf16_supported() -> bool:
    """Whether this CPU runs bfloat16 GEMMs natively (AVX512-BF16 or AMX-BF16, through oneDNN)."""
    try:
        return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


class BF16Predictor:
    """A model's network in bfloat16, its normalisation and residual add in float32.

    The weights are cast once (``refresh`` casts them again after they change). Inputs are normalised
    in float32 and cast to bfloat16; oneDNN then runs the LSTM and head GEMMs with float32
    accumulation, on AMX tiles where the CPU has them (oneDNN asks Linux for the tile state itself)
    and AVX512-BF16 otherwise. The network's output, the normalised change of state, comes back in
    float32 and is added to the float32 state: bfloat16's 8-bit mantissa would otherwise round node
    positions of half a metre to 2 mm.
    """

    threads = 1

    def __init__(self, model: DynamicsModel):
        if not bf16_supported():
            raise ConfigError("this CPU has no native bfloat16 (AVX512-BF16 or AMX); use precision fp32")
        self.model = model
        self.spec = model.spec
        self._net: DynamicsModel = model
        self.refresh()

    def refresh(self, head_only: bool = False) -> None:
        import copy

        if head_only:
            self._net.head.load_state_dict({k: v.to(torch.bfloat16) for k, v in self.model.head.state_dict().items()})
            return
        self._net = copy.deepcopy(self.model).to(torch.bfloat16).eval()

    def __call__(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        m = self.model
        m.check_inputs(states, commands)
        with torch.no_grad():
            xs = ((states - m.state_mean) / m.state_std).to(torch.bfloat16)
            us = ((commands[:, : self.spec.history] - m.command_mean) / m.command_std).to(torch.bfloat16)
            delta = self._net.core(xs, us).float()
            return states[:, -1] + delta * m.delta_std + m.delta_mean


