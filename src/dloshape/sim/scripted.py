"""Scripted gripper motions turned into joint-velocity commands (resolved rate with feedback).

Used by the pre-controller demo, the physics tests and the simulator benchmark; the controller
and the data collector command joint velocities directly.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from dloshape.sim.env import DualArmCableEnv

__all__ = ["GripperPathFollower", "wave_path"]

# A path maps time (s) to per-gripper offsets from the start: ((2, 3) position offsets, (2, 3) velocities).
Path = Callable[[float], tuple[np.ndarray, np.ndarray]]


def _rotation_error(rot: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Small-angle rotation vector taking ``rot`` to ``target`` (both 3x3, world frame)."""
    return 0.5 * np.cross(rot.T, target.T).sum(axis=0)


def wave_path(amplitude: float = 0.1, frequency: float = 0.5, spread: float = 0.0) -> Path:
    """Both grippers circle in the x-z plane and sway along y; ``spread`` moves them apart and back.

    Args:
        amplitude: Circle radius, metres.
        frequency: Turns per second.
        spread: Peak change of the gripper distance, metres (positive: apart).
    """
    w = 2 * math.pi * frequency

    def path(t: float) -> tuple[np.ndarray, np.ndarray]:
        pos = amplitude * np.array([math.sin(w * t), 0.5 * math.sin(0.5 * w * t), math.cos(w * t) - 1.0])
        vel = amplitude * w * np.array([math.cos(w * t), 0.25 * math.cos(0.5 * w * t), -math.sin(w * t)])
        # Half the distance change, along x: s(t) = (spread / 2) sin^2(w t / 2), and its rate.
        s = np.array([0.5 * spread * math.sin(0.5 * w * t) ** 2, 0.0, 0.0])
        ds = np.array([0.25 * spread * w * math.sin(w * t), 0.0, 0.0])
        return np.stack([pos - s, pos + s]), np.stack([vel - ds, vel + ds])

    return path


class GripperPathFollower:
    """Commands that make both grippers follow ``path`` from where they are at construction.

    Orientation is held at the start orientation. Feedback gain ``gain`` (1/s) corrects drift.
    """

    def __init__(self, env: DualArmCableEnv, path: Path, gain: float = 10.0):
        self.env = env
        self.path = path
        self.gain = gain
        self.start = env.grip_positions()
        self.start_rot = [env.data.site_xmat[s].reshape(3, 3).copy() for s in env.index.grip_sites]
        self.t0 = env.time

    def command(self) -> np.ndarray:
        """(12,) joint velocities for the next control period."""
        env = self.env
        t = env.time - self.t0 + env.config.control_period
        off, vel = self.path(t)
        pos = env.grip_positions()
        twists = np.zeros((2, 6))
        for k in range(2):
            twists[k, :3] = vel[k] + self.gain * (self.start[k] + off[k] - pos[k])
            rot = env.data.site_xmat[env.index.grip_sites[k]].reshape(3, 3)
            twists[k, 3:] = self.gain * _rotation_error(rot, self.start_rot[k])
        return env.twist_to_command(twists)
