"""Dynamics models: one interface (``DynamicsModel``), a registry, checkpoints and FLOP counting."""

from __future__ import annotations

from dloshape.models.base import DynamicsModel, ModelSpec, Normalization
from dloshape.models.checkpoint import load_checkpoint, load_model, save_checkpoint
from dloshape.models.registry import MODELS, build_model

__all__ = ["MODELS", "DynamicsModel", "ModelSpec", "Normalization", "build_model", "load_checkpoint", "load_model",
           "save_checkpoint"]
