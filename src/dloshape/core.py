"""The vocabulary every part shares: what a cell reports, how a command is laid out, its bound.

The simulated cell, the perceived cell, the real cell, the data collector and the controller all
speak in these terms, so none of them needs the simulator to describe an observation. ``Cell`` is
the one interface the controller drives: the simulated cell (``dloshape.sim.DualArmCableEnv``), the
perceived cell and the real cell (``dloshape.cells``) all are one.

Glossary: N cable nodes, A = 12 command entries (the left arm's 6 joint velocities, then the
right's).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from dloshape.cable_spec import CableSpec

__all__ = ["ARM_NAMES", "DEFAULT_COMMAND_BOUND", "D_L_RATIO", "JOINTS_PER_ARM", "N_JOINTS", "Cell", "Observation",
           "Status", "end_node_span", "split_arms"]

D_L_RATIO = 0.97
"""d_L, the distance at which the cable counts as overextended, as a fraction of how far it reaches:
its length L between the grippers (the simulator), the span L (n - 1) / n between its end nodes (the
MPC's stretch penalty, the real cell)."""

ARM_NAMES = ("left", "right")
"""The two arms in command order: the UR5e (left) and the RB5-850E (right)."""
JOINTS_PER_ARM = 6
N_JOINTS = len(ARM_NAMES) * JOINTS_PER_ARM
# The velocity bound epsilon (rad/s, per joint) that the controller commands within and that the
# data collector's random motions stay within, so recorded commands cover what MPC will send.
DEFAULT_COMMAND_BOUND = 0.3


def end_node_span(cable: CableSpec) -> float:
    """How far the cable's end nodes reach apart, L (n - 1) / n (``D_L_RATIO`` times it is the MPC's
    and the real cell's d_L)."""
    n = cable.n_nodes
    return cable.length * (n - 1) / n


def split_arms(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split (..., 12) joint values into the left arm's (..., 6) and the right arm's (..., 6).

    Raises:
        ValueError: If the last axis is not 12 long.
    """
    values = np.asarray(values)
    if values.ndim == 0 or values.shape[-1] != N_JOINTS:
        raise ValueError(f"expected {N_JOINTS} joint values on the last axis, got shape {values.shape}")
    return values[..., :JOINTS_PER_ARM], values[..., JOINTS_PER_ARM:]


@dataclass(frozen=True)
class Status:
    """What happened during the last control period. Failures end a trial; clipping only informs.
    ``perception_lost``: the cameras could not give all n nodes (a perceived cell only)."""

    table_contact: bool = False
    arm_contact: bool = False
    overextended: bool = False
    joint_limit: bool = False
    diverged: bool = False
    perception_lost: bool = False
    speed_clipped: bool = False
    limit_clipped: bool = False

    FAILURES = ("diverged", "table_contact", "arm_contact", "overextended", "joint_limit", "perception_lost")

    @property
    def failures(self) -> tuple[str, ...]:
        """Names of the failure flags that are set, most severe first."""
        return tuple(name for name in self.FAILURES if getattr(self, name))

    @property
    def failure(self) -> str | None:
        """The most severe failure, or ``None``."""
        failures = self.failures
        return failures[0] if failures else None

    @property
    def ok(self) -> bool:
        return not self.failures


@dataclass(frozen=True)
class Observation:
    """One observation of the cell, all in the world frame (metres, seconds, radians).

    Attributes:
        positions: (N, 3) node positions; node j is the centre-line point at arc length
            (j + 0.5) * length / N from the left gripper.
        velocities: (N, 3) node velocities.
        joint_positions: (12,) measured joint angles, left arm then right arm.
        joint_velocities: (12,) measured joint velocities.
        command: (12,) the command actually applied in the last period (after clipping).
        time: Seconds since the end of ``reset``.
        status: Failure and clipping flags.
        end_gap: Distance between the cable's right end and the right gripper, metres.
    """

    positions: np.ndarray
    velocities: np.ndarray
    joint_positions: np.ndarray
    joint_velocities: np.ndarray
    command: np.ndarray
    time: float
    status: Status
    end_gap: float


@runtime_checkable
class Cell(Protocol):
    """What ``run_trial`` needs from a cell."""

    cable: CableSpec

    @property
    def n_nodes(self) -> int:
        """n, the number of observed nodes."""
        ...

    @property
    def control_period(self) -> float:
        """Seconds one ``step`` lasts."""
        ...

    @property
    def last_observation(self) -> Observation | None:
        ...

    def step(self, command: np.ndarray) -> Observation:
        """Apply (12,) joint velocities for one control period and return the next observation."""
        ...

    def stop(self) -> None:
        """Bring both arms to rest."""
        ...
