"""What a loaded model's checkpoint says besides its weights (``model.checkpoint``).

A module of its own, below both :mod:`~dloshape.models.base` (a model holds one) and
:mod:`~dloshape.models.checkpoint` (which reads it from a file), so that neither imports the other.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dloshape.errors import DataError

__all__ = ["DEFAULT_FPS", "CheckpointInfo"]

DEFAULT_FPS = 20.0  # the dataset default: the rate of a model that did not come from a checkpoint


@dataclass(frozen=True)
class CheckpointInfo:
    """What a loaded model's checkpoint says besides its weights (``model.checkpoint``).

    Attributes:
        path: The file it was loaded from.
        fps: The rate of the data it was trained on; a control loop for the model runs at this rate.
        cable: The training data's cable (``CableSpec.to_dict()``), ``None`` if not recorded.
        train_config: The ``TrainConfig`` it was trained with, as a dict.
        data: The training data: path, episodes, seed.
        epoch: Epochs done when it was saved.
        epochs: Epochs planned.
    """

    path: str
    fps: float = DEFAULT_FPS
    cable: dict[str, Any] | None = None
    train_config: dict[str, Any] = field(default_factory=dict)
    data: dict[str, Any] = field(default_factory=dict)
    epoch: int | None = None
    epochs: int | None = None

    @classmethod
    def from_payload(cls, path: str | Path, payload: dict[str, Any]) -> CheckpointInfo:
        try:
            fps = float(payload.get("fps", DEFAULT_FPS))
        except (TypeError, ValueError):
            raise DataError(f"{path}: the checkpoint's fps is not a number ({payload.get('fps')!r})") from None
        if not 0 < fps < float("inf"):
            raise DataError(f"{path}: the checkpoint's fps must be positive, got {fps}")
        epoch, epochs = payload.get("epoch"), payload.get("epochs")
        return cls(path=str(path), fps=fps, cable=payload.get("cable"),
                   train_config=dict(payload.get("train_config") or {}), data=dict(payload.get("data") or {}),
                   epoch=None if epoch is None else int(epoch), epochs=None if epochs is None else int(epochs))
