"""Checkpoints: a model loads from its file with nothing else.

A checkpoint is a ``torch.save`` dict with ``kind = "dloshape-checkpoint"``, ``format_version``,
the ``spec`` (model, state type, history, node count, sizes), ``weights`` (including the
normalisation buffers), ``fps``, ``cable``, ``train_config``, ``epoch``, ``epochs``, and for
resuming the optimizer state.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from dloshape.errors import DataError, first_line
from dloshape.models.base import DynamicsModel, ModelSpec
from dloshape.models.checkpoint_info import DEFAULT_FPS, CheckpointInfo
from dloshape.models.registry import build_model

__all__ = ["CHECKPOINT_KIND", "CheckpointInfo", "check_pairing", "checked_weights", "load_checkpoint", "load_model",
           "model_fps", "save_checkpoint"]

CHECKPOINT_KIND = "dloshape-checkpoint"
CHECKPOINT_VERSION = 1


def save_checkpoint(path: str | Path, model: DynamicsModel, **meta: Any) -> None:
    """Write atomically: a crash never leaves a half-written checkpoint in place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"kind": CHECKPOINT_KIND, "format_version": CHECKPOINT_VERSION, "spec": model.spec.to_dict(),
               "weights": {k: v.detach().cpu() for k, v in model.state_dict().items()}, **meta}
    tmp = path.with_name(path.name + ".partial")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """The checkpoint dict, after checking it is one of ours."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: no such checkpoint")
    if path.is_dir():
        raise DataError(f"{path}: a folder, not a checkpoint file")
    if path.stat().st_size == 0:
        raise DataError(f"{path}: an empty file (0 bytes), not a checkpoint")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds for a broken file
        raise DataError(f"{path}: not a readable checkpoint ({first_line(exc)})") from None
    if not isinstance(payload, dict) or payload.get("kind") != CHECKPOINT_KIND:
        raise DataError(f"{path}: not a dloshape checkpoint")
    if payload.get("format_version") != CHECKPOINT_VERSION:
        raise DataError(f"{path}: unsupported checkpoint version {payload.get('format_version')}")
    return payload


def check_pairing(label: str, spec: ModelSpec, fps: float, *, against: str = "the data", nodes: int | None = None,
                  state: str | None = None, data_fps: float | None = None,
                  nodes_hint: str = "use interpolation to control a cable of another node count") -> None:
    """Refuse a model for data or a cell it does not fit: the one check of every command that pairs them.

    A model predicts one step of its training rate, on its node count and state type; scored or run at
    another rate it answers a question nobody asked, without a word.

    Args:
        label: How to name the model in the message (its checkpoint path, or ``--init PATH``).
        spec: The model's spec.
        fps: The model's rate (its checkpoint's fps).
        against: How to name the other side (``the data``, ``the real cell``).
        nodes: If given, the other side's node count.
        state: If given, the other side's state type (``pos`` / ``pos-vel``).
        data_fps: If given, the other side's rate, frames (or control steps) per second.
        nodes_hint: What to do about another node count (where the command has no interpolation).

    Raises:
        DataError: Naming the first field that differs, with both values.
    """
    if nodes is not None and nodes != spec.nodes:
        raise DataError(f"{label}: the model is for {spec.nodes} nodes, {against} has {nodes} ({nodes_hint})")
    if state is not None and state != spec.state:
        raise DataError(f"{label}: the model is for state type {spec.state!r}, {against} is {state!r}")
    if data_fps is not None and abs(data_fps - fps) > 1e-9 * max(fps, data_fps):
        raise DataError(f"{label}: the model was trained at {fps:g} fps, {against} runs at {data_fps:g} fps; "
                        "use a model trained at that rate")


def checked_weights(path: str | Path, payload: dict[str, Any]) -> dict[str, Any]:
    """The checkpoint's weights, refused where they are missing or hold NaN or inf (a model that
    diverged in training: every prediction, score and plan from it would be NaN).

    Raises:
        DataError: Naming the file and the first tensor at fault.
    """
    weights = payload.get("weights")
    if not isinstance(weights, dict):
        raise DataError(f"{path}: the checkpoint has no weights")
    bad = [k for k, v in weights.items()
           if torch.is_tensor(v) and v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        raise DataError(f"{path}: the checkpoint's weights hold NaN or inf (in {bad[0]}); it cannot predict anything")
    return weights


def load_model(path: str | Path, nodes: int | None = None, state: str | None = None,
               device: str | torch.device = "cpu", fps: float | None = None) -> DynamicsModel:
    """A model in eval mode from a checkpoint, optionally checked against the data it will see.

    Args:
        path: Checkpoint file.
        nodes: If given, the node count the caller's data has.
        state: If given, the state type (``pos`` / ``pos-vel``) the caller's data has.
        device: Where to put the model.
        fps: If given, the frame rate of the caller's data.

    Raises:
        DataError: A broken checkpoint, weights holding NaN or inf, or a model that does not fit the
            data (:func:`check_pairing`).
    """
    payload = load_checkpoint(path)
    try:
        spec = ModelSpec(**payload["spec"])
    except (KeyError, TypeError, ValueError) as exc:  # ConfigError is a ValueError
        raise DataError(f"{path}: the checkpoint's model spec is missing or invalid ({first_line(exc)})") from None
    info = CheckpointInfo.from_payload(path, payload)
    check_pairing(str(path), spec, info.fps, nodes=nodes, state=state, data_fps=fps)
    weights = checked_weights(path, payload)
    model = build_model(spec)
    try:
        model.load_state_dict(weights)
    except RuntimeError as exc:
        raise DataError(f"{path}: weights do not fit the {spec.model} model ({first_line(exc)})") from None
    model.checkpoint = info
    return model.to(device).eval()


def model_fps(model: DynamicsModel) -> float:
    """The rate the model was trained at: its checkpoint's fps (20, the dataset default, for a model
    that did not come from a checkpoint). A control loop for the model runs at this rate."""
    return model.checkpoint.fps if model.checkpoint is not None else DEFAULT_FPS
