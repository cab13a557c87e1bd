"""A test double: the package's simulated arms (:mod:`dloshape.cells.standin`) with faults on demand."""

from __future__ import annotations

import time

import numpy as np

from dloshape.cells import standin

__all__ = ["FaultyDriver", "SimArms"]


class FaultyDriver(standin.SimArmDriver):
    """A simulated arm whose next command can fail or hang, and whose joint readings can turn NaN."""

    def __init__(self, arms: standin.SimArms, index: int):
        super().__init__(arms, index)
        self.fail_next = False  # the next command raises, like a lost connection
        self.hang_next = 0.0  # ... or hangs this many seconds before it lands
        self.nan_joints = False  # the joint readings are NaN, like a faulty encoder or driver

    def joint_positions(self) -> np.ndarray:
        q = super().joint_positions()
        return np.full_like(q, np.nan) if self.nan_joints else q

    def speed_joints(self, velocities: np.ndarray, acceleration: float, duration: float) -> None:
        if self.fail_next:
            self.fail_next = False
            raise ConnectionError("simulated connection loss")
        if self.hang_next:
            seconds, self.hang_next = self.hang_next, 0.0
            time.sleep(seconds)
        super().speed_joints(velocities, acceleration, duration)


class SimArms(standin.SimArms):
    """Simulated arms whose drivers are :class:`FaultyDriver` s."""

    def driver(self, side: str) -> FaultyDriver:
        return FaultyDriver(self, 0 if side == "left" else 1)
