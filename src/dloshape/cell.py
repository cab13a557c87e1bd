"""The one interface the controller drives: a simulated cell or a real one.

A cell observes the cable's nodes and the joints, takes 12 joint velocities for one control
period, and can stop. ``DualArmCableEnv`` is a cell; ``PerceivedCell`` is the simulated cell seen
through the stereo cameras; ``RealCell`` (``dloshape.robots``) is the hardware. ``dloshape control``
and ``run_trial`` only use this protocol.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from dloshape.core import Observation

if TYPE_CHECKING:  # a type only: the controller, which drives any cell, does not import the simulator
    from dloshape.sim.cable import CableSpec

__all__ = ["Cell"]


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
