"""The interface every dynamics model implements, and the normalisation it carries.

Glossary: B batch, M history (the paper's m), N nodes, D per-node state size (3 or 6), A = 12.

Every model maps ``states (B, M, N, D)`` and ``commands (B, M, A)`` — X_{k-M..k-1} and
U_{k-M..k-1} in physical units — to the next state X_k ``(B, N, D)``. Inside, inputs are
normalised with the training set's statistics (held as buffers, so a checkpoint carries them), the
network predicts the normalised change X_k - X_{k-1}, and its final ``nn.Linear`` is ``self.head``
(the layer online learning adapts). Training, evaluation and the controller never branch on the
model type.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from dloshape.errors import ConfigError
from dloshape.models.checkpoint_info import CheckpointInfo

__all__ = ["N_COMMANDS", "DynamicsModel", "ModelSpec", "Normalization", "rollout"]

N_COMMANDS = 12
STATE_DIMS = {"pos": 3, "pos-vel": 6}
# Upper ends of the sizes a ModelSpec accepts, far above every model here (n <= 28, m <= 10, 256 wide, 3 layers):
# past them a model takes gigabytes before its first step.
LIMITS = {"history": 100, "nodes": 1000, "hidden": 4096, "layers": 32}


@dataclass(frozen=True)
class ModelSpec:
    """What a model is: its architecture name and the data it fits.

    Attributes:
        model: Registry name (``timeseries``, ``chain-bilstm``, ``in-bilstm``, ``transformer``).
        state: ``"pos"`` (Type 2, D = 3) or ``"pos-vel"`` (Type 1, D = 6).
        history: M, the number of past steps in the input.
        nodes: N, the number of cable nodes.
        hidden: Hidden size (model-specific default when ``None``).
        layers: Number of recurrent or encoder layers (model-specific default when ``None``).

    Each size has an upper end (``LIMITS``).
    """

    model: str = "timeseries"
    state: str = "pos"
    history: int = 5
    nodes: int = 24
    hidden: int | None = None
    layers: int | None = None

    def __post_init__(self) -> None:
        if self.state not in STATE_DIMS:
            raise ConfigError(f"state must be 'pos' (Type 2) or 'pos-vel' (Type 1), got {self.state!r}")
        for name, lowest in (("history", 1), ("nodes", 2), ("hidden", 1), ("layers", 1)):
            value = getattr(self, name)
            if value is not None and not lowest <= value <= LIMITS[name]:
                raise ConfigError(f"{name} must be in {lowest}..{LIMITS[name]}, got {value}")

    @property
    def dim(self) -> int:
        return STATE_DIMS[self.state]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Normalization:
    """Per-feature statistics: states and deltas (N, D), commands (A,)."""

    state_mean: np.ndarray
    state_std: np.ndarray
    delta_mean: np.ndarray
    delta_std: np.ndarray
    command_mean: np.ndarray
    command_std: np.ndarray

    @classmethod
    def identity(cls, nodes: int, dim: int) -> Normalization:
        z, o = np.zeros((nodes, dim)), np.ones((nodes, dim))
        return cls(z, o, z, o, np.zeros(N_COMMANDS), np.ones(N_COMMANDS))

    @classmethod
    def fit(cls, states: np.ndarray, commands: np.ndarray) -> Normalization:
        """From episodes: ``states`` (E, T, N, D), ``commands`` (E, T, A)."""
        s = np.asarray(states, dtype=np.float64)
        flat = s.reshape(-1, *s.shape[2:])
        deltas = np.diff(s, axis=1).reshape(-1, *s.shape[2:])
        cmd = np.asarray(commands, dtype=np.float64).reshape(-1, commands.shape[-1])

        def std(x: np.ndarray) -> np.ndarray:
            return np.maximum(x.std(axis=0), 1e-6)

        return cls(flat.mean(axis=0), std(flat), deltas.mean(axis=0), std(deltas), cmd.mean(axis=0), std(cmd))


class DynamicsModel(nn.Module):
    """Base class: normalisation buffers, the residual output, and rollouts.

    Subclasses implement :meth:`core` on normalised inputs and define ``self.head``.
    """

    head: nn.Linear
    state_mean: torch.Tensor
    state_std: torch.Tensor
    delta_mean: torch.Tensor
    delta_std: torch.Tensor
    command_mean: torch.Tensor
    command_std: torch.Tensor

    def __init__(self, spec: ModelSpec):
        super().__init__()
        self.spec = spec
        self.checkpoint: CheckpointInfo | None = None  # set by load_model
        n, d = spec.nodes, spec.dim
        self.register_buffer("state_mean", torch.zeros(n, d))
        self.register_buffer("state_std", torch.ones(n, d))
        self.register_buffer("delta_mean", torch.zeros(n, d))
        self.register_buffer("delta_std", torch.ones(n, d))
        self.register_buffer("command_mean", torch.zeros(N_COMMANDS))
        self.register_buffer("command_std", torch.ones(N_COMMANDS))

    # --- to implement ------------------------------------------------------------------------
    def core(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        """Normalised ``states (B, M, N, D)``, ``commands (B, M, A)`` -> normalised delta (B, N, D)."""
        raise NotImplementedError

    # --- shared ------------------------------------------------------------------------------
    def set_normalization(self, norm: Normalization) -> None:
        n, d = self.spec.nodes, self.spec.dim
        for name in ("state_mean", "state_std", "delta_mean", "delta_std"):
            value = np.asarray(getattr(norm, name))
            if value.shape != (n, d):
                raise ConfigError(f"normalisation {name} has shape {value.shape}, the model needs ({n}, {d})")
            getattr(self, name).copy_(torch.as_tensor(value, dtype=torch.float32))
        self.command_mean.copy_(torch.as_tensor(norm.command_mean, dtype=torch.float32))
        self.command_std.copy_(torch.as_tensor(norm.command_std, dtype=torch.float32))

    def normalization(self) -> Normalization:
        return Normalization(*(getattr(self, k).detach().cpu().double().numpy() for k in (
            "state_mean", "state_std", "delta_mean", "delta_std", "command_mean", "command_std")))

    def check_inputs(self, states: torch.Tensor, commands: torch.Tensor) -> None:
        spec = self.spec
        expected = (spec.history, spec.nodes, spec.dim)
        if states.dim() != 4 or tuple(states.shape[1:]) != expected:
            raise ConfigError(f"states must have shape (B, {expected[0]}, {expected[1]}, {expected[2]}) for this "
                              f"model (history, nodes, state size), got {tuple(states.shape)}")
        if commands.dim() != 3 or commands.shape[0] != states.shape[0] or commands.shape[1] < spec.history \
                or commands.shape[2] != N_COMMANDS:
            raise ConfigError(f"commands must have shape (B, {spec.history}, 12), got {tuple(commands.shape)}")

    def normalized_delta(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        """The network's raw output: the normalised change of state (B, N, D)."""
        xs = (states - self.state_mean) / self.state_std
        us = (commands[:, : self.spec.history] - self.command_mean) / self.command_std
        return self.core(xs, us)

    def forward(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        """X_k (B, N, D) from X_{k-M..k-1} (B, M, N, D) and U_{k-M..k-1} (B, M, A)."""
        delta = self.normalized_delta(states, commands)
        return states[:, -1] + delta * self.delta_std + self.delta_mean

    def target_delta(self, states: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """The normalised change that would map the last input state onto ``target`` (B, N, D)."""
        return (target - states[:, -1] - self.delta_mean) / self.delta_std

    def rollout(self, states: torch.Tensor, commands: torch.Tensor, horizon: int) -> torch.Tensor:
        """Recursive prediction: ``commands (B, M + H - 1, A)`` -> ``(B, H, N, D)``, predictions fed back."""
        m = self.spec.history
        if commands.shape[1] < m + horizon - 1:
            raise ConfigError(f"a rollout of {horizon} steps needs {m + horizon - 1} commands, got {commands.shape[1]}")
        return rollout(self, states, commands, horizon)


def rollout(predict: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], states: torch.Tensor,
            commands: torch.Tensor, horizon: int) -> torch.Tensor:
    """Roll any batched predictor out: ``states (B, M, N, D)``, ``commands (B, M - 1 + H, A)`` ->
    ``(B, H, N, D)``; step i sees the last M states (predictions fed back) and commands i .. i + M - 1."""
    fused = getattr(predict, "rollout", None)  # a predictor that rolls out in one call (the native fast path)
    if fused is not None and not isinstance(predict, DynamicsModel):
        result = fused(states, commands, horizon)
        if result is not None:
            return result
    m = states.shape[1]
    window = states
    out = []
    for i in range(horizon):
        nxt = predict(window, commands[:, i:i + m])
        out.append(nxt)
        window = torch.cat([window[:, 1:], nxt[:, None]], dim=1)
    return torch.stack(out, dim=1)
