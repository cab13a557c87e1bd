"""The baselines a DE-MPC is measured against, on the same trials.

- :class:`JacobianServo` (``--method jacobian``), the standard peer baseline: servoing on a local
  linear model of the cable, u = -alpha (J^T J + lambda I)^-1 J^T (x - x_d), clipped to +-epsilon.
  J (3N x 12: metres of node motion per rad/s of joint command over one control period) starts
  from central finite differences of the learnt model at the start state and is refined online by
  Broyden's update, J <- J + gamma (dx - J u) u^T / u^T u, whenever the command was large enough to
  be informative. UM-ARM-Lab's adaptive Jacobian and Yu et al.'s online-updated Jacobian (T-RO
  2023) are of this family.
- :class:`JointServo` (``--method oracle``), a sanity check rather than a controller: a joint-space
  servo straight to the joint configuration recorded with the target, within +-epsilon. It needs no
  model; if it scores about 100 % within seconds, the protocol measures gripper matching, not shape
  control.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from dloshape.core import DEFAULT_COMMAND_BOUND, N_JOINTS
from dloshape.errors import ConfigError
from dloshape.models.fast import Predictor

__all__ = ["JacobianConfig", "JacobianServo", "JointServo", "OracleConfig"]


@dataclass(frozen=True)
class JacobianConfig:
    """Attributes:
        gain: alpha, the fraction of the least-squares correction applied per step.
        damping: lambda, Tikhonov damping of J^T J, m^2 / (rad/s)^2 (J's entries are of order
            1e-2 m per rad/s: a 0.3 rad/s joint moves a node about a centimetre in 50 ms).
        broyden: gamma, the Broyden update's step (0: J stays the model's).
        min_command: Norm of the command (rad/s) below which J is not updated (too little motion
            to tell the Jacobian from noise).
        probe: Finite-difference step of the initial J, rad/s.
        command_bound: epsilon, rad/s.
    """

    gain: float = 0.5
    damping: float = 1e-4
    broyden: float = 0.1
    min_command: float = 0.02
    probe: float = 0.05
    command_bound: float = DEFAULT_COMMAND_BOUND

    def __post_init__(self) -> None:
        if not (0 < self.gain <= 1 and self.damping >= 0 and 0 <= self.broyden <= 1 and self.min_command >= 0
                and self.probe > 0 and 0 < self.command_bound <= np.pi):
            raise ConfigError("jacobian: gain in (0, 1], damping >= 0, broyden in [0, 1], min_command >= 0, "
                              "probe > 0 and command_bound in (0, pi]")


class JacobianServo:
    """Jacobian servoing to ``target`` (N, 3) in the model's node space.

    Args:
        predict: The model's one-step prediction (for the initial J only).
        history: The model's m.
        target: The target shape on the model's N nodes.
        start_states: (m, N, D) model states at the start (the cable at rest).
        config: Gains and bounds.
        device: Where the predictor's model is (``cpu``, ``cuda``, ``cuda:N``).
    """

    def __init__(self, predict: Predictor, history: int, target: np.ndarray, start_states: np.ndarray,
                 config: JacobianConfig | None = None, device: str | torch.device = "cpu"):
        from dloshape.runtime import check_device

        self.config = config or JacobianConfig()
        self.device = check_device(device)
        self.target = np.asarray(target, dtype=float).reshape(-1)
        self.jacobian = self._finite_differences(predict, history, start_states)
        self.updates = 0
        self.last_solve_ms = 0.0

    def _finite_differences(self, predict: Predictor, history: int, states: np.ndarray) -> np.ndarray:
        h = self.config.probe
        probes = np.concatenate([np.eye(N_JOINTS) * h, -np.eye(N_JOINTS) * h])  # (24, 12)
        commands = np.zeros((2 * N_JOINTS, history, N_JOINTS))
        commands[:, -1] = probes  # the command applied now; the past ones were zero (at rest)
        device = self.device
        batch = torch.as_tensor(np.repeat(states[None], 2 * N_JOINTS, axis=0), dtype=torch.float32, device=device)
        with torch.no_grad():
            out = predict(batch, torch.as_tensor(commands, dtype=torch.float32, device=device)).cpu().numpy()[..., :3]
        out = out.reshape(2 * N_JOINTS, -1).astype(float)
        return ((out[:N_JOINTS] - out[N_JOINTS:]) / (2 * h)).T  # (3N, 12)

    def step(self, positions: np.ndarray) -> np.ndarray:
        """The command for the measured node positions (N, 3), model space."""
        start = time.perf_counter()
        cfg = self.config
        j = self.jacobian
        error = np.asarray(positions, dtype=float).reshape(-1) - self.target
        u = -cfg.gain * np.linalg.solve(j.T @ j + cfg.damping * np.eye(N_JOINTS), j.T @ error)
        u = np.clip(u, -cfg.command_bound, cfg.command_bound)
        self.last_solve_ms = 1000 * (time.perf_counter() - start)
        return u

    def learn(self, before: np.ndarray, command: np.ndarray, after: np.ndarray) -> None:
        """Broyden's update from one step: positions ``before`` -> ``after`` (N, 3) under ``command`` (12,)."""
        u = np.asarray(command, dtype=float)
        if self.config.broyden == 0 or np.linalg.norm(u) < self.config.min_command:
            return
        dx = (np.asarray(after, dtype=float) - np.asarray(before, dtype=float)).reshape(-1)
        self.jacobian += self.config.broyden * np.outer(dx - self.jacobian @ u, u) / float(u @ u)
        self.updates += 1


@dataclass(frozen=True)
class OracleConfig:
    """Attributes:
        time_constant: Seconds: the servo commands (q* - q) / time_constant, clipped to epsilon.
        command_bound: epsilon, rad/s.
    """

    time_constant: float = 0.25
    command_bound: float = DEFAULT_COMMAND_BOUND

    def __post_init__(self) -> None:
        if not (self.time_constant > 0 and 0 < self.command_bound <= np.pi):
            raise ConfigError("oracle: time_constant > 0 and command_bound in (0, pi]")


class JointServo:
    """The oracle: servo the 12 joints to ``target_joints`` (the configuration recorded with the target)."""

    def __init__(self, target_joints: np.ndarray, config: OracleConfig | None = None):
        q = np.asarray(target_joints, dtype=float)
        if q.shape != (N_JOINTS,) or not np.isfinite(q).all():
            raise ConfigError(f"the oracle needs the target's {N_JOINTS} finite joint angles, got shape {q.shape}")
        self.target_joints = q
        self.config = config or OracleConfig()
        self.last_solve_ms = 0.0

    def step(self, joint_positions: np.ndarray) -> np.ndarray:
        start = time.perf_counter()
        cfg = self.config
        u = np.clip((self.target_joints - np.asarray(joint_positions, dtype=float)) / cfg.time_constant,
                    -cfg.command_bound, cfg.command_bound)
        self.last_solve_ms = 1000 * (time.perf_counter() - start)
        return u
