"""The bundled default model (see MODEL_CARD.md in this folder) and its demo target."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from dloshape.errors import DataError

__all__ = ["DEFAULT_CHECKPOINT", "default_checkpoint", "demo_target"]

DEFAULT_CHECKPOINT = "default.pt"


def default_checkpoint() -> Path:
    """Path of the bundled checkpoint (time-series bi-LSTM, Type 2, m = 5, original cable)."""
    path = Path(str(files("dloshape.pretrained").joinpath(DEFAULT_CHECKPOINT)))
    if not path.exists():
        raise DataError(f"{path}: the bundled model is missing from this installation; pass --checkpoint")
    return path


def demo_target() -> Path:
    """Path of the bundled demo target shape (24, 3) for the original cable."""
    return Path(str(files("dloshape.pretrained").joinpath("demo_target.npy")))
