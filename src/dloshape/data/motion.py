"""Random dual-arm motions for data collection: the arms are "sequentially positioned in random
configurations" (paper, §III-B) through joint-space waypoints that are checked before use.

A waypoint is accepted only if, at the waypoint and at points along the straight joint-space path
to it, no arm touches the table or the other arm (with a safety margin), every joint stays inside
its limits, both grippers stay above the table, and the grippers are neither so far apart that
the cable would be overstretched nor so close that it would fold on itself.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

from dloshape.core import DEFAULT_COMMAND_BOUND, N_JOINTS
from dloshape.errors import ConfigError
from dloshape.sim import mujoco  # MuJoCo as dloshape.sim imports it: under a checked MUJOCO_GL
from dloshape.sim.env import DualArmCableEnv
from dloshape.sim.scene import ARMS

__all__ = ["MotionConfig", "WaypointMotion"]


@dataclass(frozen=True)
class MotionConfig:
    """Settings of the random waypoint motion.

    Attributes:
        command_bound: epsilon, the largest joint velocity commanded, rad/s.
        step_big: Largest waypoint offset of the shoulder/elbow joints from the current setpoint, rad.
        step_small: Largest waypoint offset of the wrist joints, rad.
        min_speed_fraction: Each waypoint is approached at a random fraction in
            [min_speed_fraction, 1] of ``command_bound``.
        pause_probability: Chance of holding still for a random 0.2-1 s after reaching a waypoint.
        max_grip_distance: Largest gripper distance as a fraction of the cable length.
        min_grip_distance: Smallest gripper distance as a fraction of the cable length.
        min_grip_height: Lowest gripper height above the table, metres.
        collision_margin: Clearance kept between arms and from the table, metres.
        path_checks: Points checked along the path to a waypoint.
        max_tries: Candidate waypoints drawn before the arms just hold still for a moment.
    """

    command_bound: float = DEFAULT_COMMAND_BOUND
    step_big: float = 0.5
    step_small: float = 0.9
    min_speed_fraction: float = 0.3
    pause_probability: float = 0.15
    max_grip_distance: float = 0.92
    min_grip_distance: float = 0.3
    min_grip_height: float = 0.15
    collision_margin: float = 0.03
    path_checks: int = 5
    max_tries: int = 50

    def __post_init__(self) -> None:
        if not 0 < self.command_bound <= math.pi:
            raise ConfigError(f"MotionConfig.command_bound must be in (0, pi] rad/s, got {self.command_bound}")
        if not 0 < self.min_grip_distance < self.max_grip_distance < 1:
            raise ConfigError("MotionConfig needs 0 < min_grip_distance < max_grip_distance < 1")
        if not 0 < self.min_speed_fraction <= 1:
            raise ConfigError(f"MotionConfig.min_speed_fraction must be in (0, 1], got {self.min_speed_fraction}")


class WaypointMotion:
    """Produces joint-velocity commands that move the cell through random feasible waypoints.

    Args:
        env: The cell (its model is copied for the feasibility checks, never modified).
        rng: The episode's random generator.
        config: Motion settings.
    """

    def __init__(self, env: DualArmCableEnv, rng: np.random.Generator, config: MotionConfig | None = None):
        self.env = env
        self.rng = rng
        self.config = config or MotionConfig()
        self._model = copy.deepcopy(env.model)
        arm_geoms = np.concatenate(env.index.arm_geoms)
        self._model.geom_margin[arm_geoms] = self.config.collision_margin
        self._data = mujoco.MjData(self._model)
        self._groups = env.geom_groups
        big = np.array([link.big for _, arm in ARMS for link in arm.links])
        self._step = np.where(big, self.config.step_big, self.config.step_small)
        self._target: np.ndarray | None = None
        self._speed = 0.0
        self._pause = 0
        self.waypoints = 0
        self.rejected = 0

    # ----------------------------------------------------------------------------------------
    def command(self, setpoint: np.ndarray | None = None) -> np.ndarray:
        """(12,) joint velocities for the next control period, all within ``command_bound``.

        Args:
            setpoint: The integrated command (12,) rad; ``None``: the simulated cell's
                (``env.data.act``). The real cell integrates its own from its measured start.
        """
        env, cfg = self.env, self.config
        if self._pause > 0:
            self._pause -= 1
            return np.zeros(N_JOINTS)
        setpoint = env.data.act.copy() if setpoint is None else np.asarray(setpoint, dtype=float)
        period = env.config.control_period
        if self._target is None or np.abs(self._target - setpoint).max() < 1e-6:
            if self._target is not None and self.rng.random() < cfg.pause_probability:
                self._target = None
                self._pause = int(self.rng.integers(4, 21))
                return np.zeros(N_JOINTS)
            self._target = self._next_waypoint(setpoint)
            self._speed = cfg.command_bound * self.rng.uniform(cfg.min_speed_fraction, 1.0)
            if self._target is None:
                self._pause = 10
                return np.zeros(N_JOINTS)
        delta = self._target - setpoint
        # A straight line in joint space at a speed of at most self._speed on the slowest joint.
        scale = min(1.0, self._speed * period / max(float(np.abs(delta).max()), 1e-12))
        return delta * scale / period

    def feasible(self, q: np.ndarray) -> bool:
        """Whether the arms at joint angles ``q`` (12,) are a safe configuration for this cable."""
        env, cfg, m, d = self.env, self.config, self._model, self._data
        lo, hi = env.setpoint_limits
        if (q < lo).any() or (q > hi).any():
            return False
        d.qpos[env.index.arm_qpos] = q
        mujoco.mj_kinematics(m, d)
        grips = d.site_xpos[list(env.index.grip_sites)]
        distance = float(np.linalg.norm(grips[0] - grips[1]))
        length = env.cable.length
        if not cfg.min_grip_distance * length <= distance <= cfg.max_grip_distance * length:
            return False
        if grips[:, 2].min() < cfg.min_grip_height:
            return False
        mujoco.mj_collision(m, d)
        if d.ncon:
            groups = self._groups[d.contact.geom[: d.ncon]]
            g_min, g_max = groups.min(axis=1), groups.max(axis=1)
            if (((g_min == 0) & (g_max >= 2)) | ((g_min == 2) & (g_max == 3))).any():
                return False
        return True

    def _next_waypoint(self, setpoint: np.ndarray) -> np.ndarray | None:
        cfg = self.config
        for _ in range(cfg.max_tries):
            candidate = setpoint + self.rng.uniform(-1.0, 1.0, N_JOINTS) * self._step
            path = [setpoint + (candidate - setpoint) * f for f in np.linspace(0, 1, cfg.path_checks + 1)[1:]]
            if all(self.feasible(q) for q in path):
                self.waypoints += 1
                return candidate
            self.rejected += 1
        return None

