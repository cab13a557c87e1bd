"""Model name -> class. The one place that knows every architecture."""

from __future__ import annotations

import torch

from dloshape.errors import ConfigError
from dloshape.models.base import DynamicsModel, ModelSpec
from dloshape.models.chain_bilstm import ChainBiLSTM
from dloshape.models.in_bilstm import INBiLSTM
from dloshape.models.timeseries import TimeSeriesBiLSTM
from dloshape.models.transformer import NodeTransformer
from dloshape.runtime import check_memory

__all__ = ["MODELS", "build_model"]

MODELS: dict[str, type[DynamicsModel]] = {
    "timeseries": TimeSeriesBiLSTM,
    "chain-bilstm": ChainBiLSTM,
    "in-bilstm": INBiLSTM,
    "transformer": NodeTransformer,
}

# Named architecture presets: the paper's simulation and real-world time-series models.
PRESETS = {"sim": {"hidden": 150, "layers": 2}, "real": {"hidden": 128, "layers": 3}}


def build_model(spec: ModelSpec) -> DynamicsModel:
    """A freshly initialised model for ``spec``.

    Raises:
        ConfigError: An unknown model, or one whose weights would not fit in the memory available
            (sized first on PyTorch's meta device, which allocates nothing).
    """
    if spec.model not in MODELS:
        raise ConfigError(f"unknown model {spec.model!r}; choose one of {', '.join(MODELS)}")
    with torch.device("meta"):
        sized = MODELS[spec.model](spec)
    weights = sum(t.numel() * t.element_size() for t in (*sized.parameters(), *sized.buffers()))
    params = sum(p.numel() for p in sized.parameters())
    check_memory(weights, f"the {spec.model} model ({params / 1e6:.0f} M parameters)",
                 "choose a smaller --hidden, --layers or --history")
    return MODELS[spec.model](spec)
