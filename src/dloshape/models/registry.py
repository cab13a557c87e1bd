"""Model name -> class. The one place that knows every architecture."""

from __future__ import annotations

from dloshape.errors import ConfigError
from dloshape.models.base import DynamicsModel, ModelSpec
from dloshape.models.chain_bilstm import ChainBiLSTM
from dloshape.models.in_bilstm import INBiLSTM
from dloshape.models.timeseries import TimeSeriesBiLSTM
from dloshape.models.transformer import NodeTransformer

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
    """A freshly initialised model for ``spec``."""
    if spec.model not in MODELS:
        raise ConfigError(f"unknown model {spec.model!r}; choose one of {', '.join(MODELS)}")
    return MODELS[spec.model](spec)
