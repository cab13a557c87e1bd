"""A test double: the simulated arms as :class:`ArmDriver` s, so the safety layer and ``RealCell`` run
against the simulator exactly as they would against the hardware."""

from __future__ import annotations

import threading
import time

import numpy as np

from dloshape.core import N_JOINTS, Observation
from dloshape.sim.env import DualArmCableEnv

__all__ = ["SimArmDriver", "SimArms"]


class SimArms:
    """Holds the pending command of both simulated arms; ``tick()`` advances the cell one period."""

    def __init__(self, env: DualArmCableEnv):
        self.env = env
        self.pending = np.zeros(N_JOINTS)
        self.stops = [0, 0]
        self.lock = threading.Lock()

    def driver(self, side: str) -> SimArmDriver:
        return SimArmDriver(self, 0 if side == "left" else 1)

    def tick(self) -> Observation:
        with self.lock:
            command = self.pending.copy()
        return self.env.step(command)


class SimArmDriver:
    """One simulated arm: velocities are applied at the next ``SimArms.tick``."""

    def __init__(self, arms: SimArms, index: int):
        self.arms = arms
        self.index = index
        self.fail_next = False  # tests set this to make the next command raise, like a lost connection
        self.hang_next = 0.0  # ... or make the next command hang this many seconds before it lands
        self.nan_joints = False  # ... or make the joint readings NaN, like a faulty encoder or driver

    def joint_positions(self) -> np.ndarray:
        q = self.arms.env.joint_positions()[6 * self.index: 6 * self.index + 6]
        return np.full_like(q, np.nan) if self.nan_joints else q

    def speed_joints(self, velocities: np.ndarray, acceleration: float, duration: float) -> None:
        if self.fail_next:
            self.fail_next = False
            raise ConnectionError("simulated connection loss")
        if self.hang_next:
            seconds, self.hang_next = self.hang_next, 0.0
            time.sleep(seconds)
        with self.arms.lock:
            self.arms.pending[6 * self.index: 6 * self.index + 6] = velocities

    def stop(self) -> None:
        with self.arms.lock:
            self.arms.pending[6 * self.index: 6 * self.index + 6] = 0.0
            self.arms.stops[self.index] += 1
