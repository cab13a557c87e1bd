"""The end servo (``--method ends``): shape control without a model, by matching the cable's ends.

A cable held at both ends settles, quasi-statically, into the equilibrium its two grippers' poses
ask for. The servo reads each end of the target as a *feature*: the end node (rigid with its
gripper) and the chord from it to the next node (which bends with the cable, but about as the
gripper turns). It then works look-then-move, as a visual servo on a slow, ringing plant must:

- **move** (every control step): drive each gripper so that its end feature, carried rigidly with
  the gripper by the arms' forward kinematics, reaches the target's; the command comes from the
  arms' own kinematics (resolved rate), never from the swinging cable, so nothing in the loop can
  pump energy into the swing;
- **look** (whenever the cable has settled and the kinematic features have arrived): re-read
  each end's feature in its gripper's frame from the measured nodes, which corrects for the chord
  not being rigid.

Each reading moves the fixed point closer to the target's ends, as long as the chord turns with its
gripper by less than twice as much; where it does not (a buckled cable can snap), a reading makes
the settled shape worse. So a reading is kept only while the settled shape error improves: when
it does not, the servo returns to the best reading and reads no more. What the ends leave open is each
gripper's roll about the cable and the shapes that are not determined by their ends (several
equilibria): the servo does not see those. The hold study measures how often that matters.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from dloshape.control.judge import node_speed, shape_errors
from dloshape.core import DEFAULT_COMMAND_BOUND, N_JOINTS
from dloshape.errors import ConfigError

__all__ = ["EndServo", "EndServoConfig", "GripperKinematics", "end_features"]


@runtime_checkable
class GripperKinematics(Protocol):
    """What the end servo needs of a cell besides its observations: the arms' kinematics."""

    @property
    def control_period(self) -> float:
        """Seconds one step lasts."""
        ...

    def grip_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """The grippers' points (2, 3) and orientations (2, 3, 3) in the world frame, left then right."""
        ...

    def twist_to_command(self, twists: np.ndarray, *, limit_zone: float = 0.0) -> np.ndarray:
        """Joint velocities (12,) that move the grippers with ``twists`` (2, 6): linear, angular;
        joints within ``limit_zone`` rad of a limit, moving towards it, weighted out (0: none)."""
        ...


@dataclass(frozen=True)
class EndServoConfig:
    """Attributes:
        gain: Fraction of the remaining kinematic end error corrected per control step.
        settle_speed: m/s, RMS over the nodes: the cable has settled and the ends may be re-read ...
        settle_time: ... once it has stayed below ``settle_speed`` this many seconds. A swinging cable
            passes below any speed at each turning point of its swing; a reading taken there is of a
            deflected shape. So this is at least half the slowest swing's period (the original
            cable's first mode: 1.6 Hz, half a period 0.31 s; ``dloshape cables``).
        aligned: Metres: re-read only once the kinematic features are this close to the target's
            (the end node's distance, and the chord's angle times its length).
        min_steps: Control steps between two readings.
        limit_zone: rad: a joint this close to its limit and moving towards it is weighted out of
            the resolved rate (``GripperKinematics.twist_to_command``): the target's joints are
            within the limits, but the straight path of the ends there need not keep them so.
        command_bound: epsilon, rad/s (the command is scaled down as a whole to stay within it).
        max_acceleration: rad/s^2, or ``None`` (no bound). Smooth motion: the command's peak follows
            the braking curve sqrt(2 a d) of the largest joint's remaining travel d (so the arms
            decelerate in time, rather than overshoot as a rate limit on a proportional command
            does), and no joint's command changes by more than a times the control period per step.
    """

    gain: float = 0.3
    settle_speed: float = 0.01
    settle_time: float = 0.5
    aligned: float = 0.002
    min_steps: int = 5
    limit_zone: float = 0.3
    command_bound: float = DEFAULT_COMMAND_BOUND
    max_acceleration: float | None = None

    def __post_init__(self) -> None:
        if not (0 < self.gain <= 1 and 0 < self.settle_speed < np.inf and 0 <= self.settle_time < np.inf
                and 0 < self.aligned < np.inf and self.min_steps >= 1 and 0 <= self.limit_zone < np.inf
                and 0 < self.command_bound <= np.pi
                and (self.max_acceleration is None or 0 < self.max_acceleration < np.inf)):
            raise ConfigError("ends: gain in (0, 1], settle_speed > 0, settle_time >= 0, aligned > 0, "
                              "min_steps >= 1, limit_zone >= 0, command_bound in (0, pi] and max_acceleration > 0")


def end_features(positions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each end's node (2, 3), the unit chord from it to its neighbour (2, 3) and the chord's length (2,)."""
    x = np.asarray(positions, dtype=float)
    if x.ndim != 2 or x.shape[0] < 2 or x.shape[1] != 3:
        raise ConfigError(f"the end servo needs (n >= 2, 3) node positions, got shape {x.shape}")
    nodes = np.stack([x[0], x[-1]])
    chords = np.stack([x[1] - x[0], x[-2] - x[-1]])
    lengths = np.linalg.norm(chords, axis=1)
    if (lengths <= 0).any():
        raise ConfigError("the end servo needs distinct end nodes: two neighbours coincide")
    return nodes, chords / lengths[:, None], lengths


class EndServo:
    """Look-then-move servo of both cable ends to ``target``'s (see the module's docstring).

    Args:
        kinematics: The cell's arms (:class:`GripperKinematics`).
        target: (n, 3) the target shape, in the cell's nodes (node 0 at the left gripper).
        positions: (n, 3) the measured shape now (the first reading of the ends).
        config: Gains and thresholds.
    """

    def __init__(self, kinematics: GripperKinematics, target: np.ndarray, positions: np.ndarray,
                 config: EndServoConfig | None = None):
        self.kinematics = kinematics
        self.config = config or EndServoConfig()
        self.target = np.asarray(target, dtype=float)
        self.goal_nodes, self.goal_chords, _ = end_features(target)
        self.readings = 0
        self.reading_done = False  # a reading made the settled shape worse: back to the best, and no more
        self.last_solve_ms = 0.0
        self._since = 0
        self._slow = 0  # control steps the cable has moved slower than settle_speed
        self._last_command = np.zeros(N_JOINTS)
        self._best: tuple[float, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._read(positions)

    def _read(self, positions: np.ndarray) -> None:
        """Each end's node and chord in its gripper's frame, from the measured shape."""
        points, frames = self.kinematics.grip_frames()
        nodes, chords, self._lengths = end_features(positions)
        self._local_nodes = np.einsum("kji,kj->ki", frames, nodes - points)
        self._local_chords = np.einsum("kji,kj->ki", frames, chords)
        self.readings += 1
        self._since = 0

    def _look(self, positions: np.ndarray) -> None:
        """Settled on the current reading's fixed point: keep it and read again if the shape is the
        best yet; otherwise go back to the best reading's and stop reading."""
        error = float(shape_errors(positions, self.target))
        if self._best is None or error < self._best[0]:
            self._best = (error, self._local_nodes, self._local_chords, self._lengths)
            self._read(positions)
        else:
            _, self._local_nodes, self._local_chords, self._lengths = self._best
            self.reading_done = True

    def step(self, positions: np.ndarray, velocities: np.ndarray) -> np.ndarray:
        """The command (12,) for the measured nodes (n, 3) and their velocities (n, 3)."""
        start = time.perf_counter()
        cfg = self.config
        points, frames = self.kinematics.grip_frames()
        offsets = np.einsum("kij,kj->ki", frames, self._local_nodes)  # gripper point -> end node, world
        chords = np.einsum("kij,kj->ki", frames, self._local_chords)
        position_error = self.goal_nodes - (points + offsets)
        turn = np.cross(chords, self.goal_chords)  # axis times sin(angle): no roll about the chord
        misaligned = max(float(np.linalg.norm(position_error, axis=1).max()),
                         float((np.linalg.norm(turn, axis=1) * self._lengths).max()))
        self._slow = self._slow + 1 if node_speed(velocities) < cfg.settle_speed else 0
        self._since += 1
        period = self.kinematics.control_period
        settled = self._slow * period >= cfg.settle_time - 1e-9
        if not self.reading_done and misaligned < cfg.aligned and settled and self._since >= cfg.min_steps:
            self._look(positions)  # the move below already heads for the new fixed point next step
        angular = cfg.gain * turn / period
        linear = cfg.gain * position_error / period - np.cross(angular, offsets)  # the end node, not the point
        u = np.asarray(self.kinematics.twist_to_command(np.concatenate([linear, angular], axis=1),
                                                              limit_zone=cfg.limit_zone), dtype=float)
        if u.shape != (N_JOINTS,):
            raise ConfigError(f"twist_to_command must return ({N_JOINTS},) joint velocities, got {u.shape}")
        peak = float(np.abs(u).max())
        allowed = cfg.command_bound
        if cfg.max_acceleration is not None:  # brake in time: the largest joint's travel left is peak * period / gain
            allowed = min(allowed, float(np.sqrt(2 * cfg.max_acceleration * peak * period / cfg.gain)))
        if peak > allowed:
            u = u * (allowed / peak)  # scaled as a whole: the direction of the motion is kept
        if cfg.max_acceleration is not None:
            change = cfg.max_acceleration * period
            u = self._last_command + np.clip(u - self._last_command, -change, change)
        self._last_command = u
        self.last_solve_ms = 1000 * (time.perf_counter() - start)
        return u
