"""``RealCell``: two safe arms and a source of cable nodes behind the ``Cell`` interface.

Each ``step`` sends both arms their 6 joint velocities through the safety layer, waits for the end
of the control period (the paper's real loop: 5 Hz), and observes the nodes from the node source
(stereo perception in the real system) and the joint angles from the drivers. What the simulator
can see but a real cell cannot — table contact, arm-arm contact — is left to the robots' own
protective stops, which surface as driver errors and stop both arms. Overextension is flagged when
the end nodes are further apart than d_L.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from dloshape.core import N_JOINTS, Observation, Status, split_arms
from dloshape.robots.safety import SafeArm, SafetyStop
from dloshape.sim.cable import CableSpec

__all__ = ["NodeSource", "RealCell"]

# Returns the cable's (n, 3) nodes in the robot frame, or None when they cannot be seen.
NodeSource = Callable[[], "np.ndarray | None"]


class RealCell:
    """Args:
        left, right: The safe UR5e and RB5 arms.
        nodes: The node source.
        cable: The cable's spec (its n and length).
        control_period: Seconds per step (0.2 s in the paper's real system).
        overextension_ratio: d_L as a fraction of the largest node span.
        wait: Called with the seconds left in the period (``time.sleep`` by default; the simulated
            harness advances the simulator instead).
    """

    def __init__(self, left: SafeArm, right: SafeArm, nodes: NodeSource, cable: CableSpec, control_period: float = 0.2,
                 overextension_ratio: float = 0.97, wait: Callable[[float], None] = time.sleep):
        self.left, self.right = left, right
        self.nodes = nodes
        self.cable = cable
        self._period = control_period
        n = cable.n_nodes
        self.d_L = overextension_ratio * cable.length * (n - 1) / n
        self._wait = wait
        self._t0 = time.monotonic()
        self._deadline = self._t0
        self._last: Observation | None = None

    @property
    def n_nodes(self) -> int:
        return self.cable.n_nodes

    @property
    def control_period(self) -> float:
        return self._period

    @property
    def last_observation(self) -> Observation | None:
        return self._last

    def observe(self, command: np.ndarray | None = None, clipped: bool = False) -> Observation:
        nodes = self.nodes()
        q = np.concatenate([self.left.joint_positions(), self.right.joint_positions()])
        previous = self._last
        lost = nodes is None
        if nodes is None:
            positions = previous.positions if previous is not None else np.full((self.n_nodes, 3), np.nan)
        else:
            positions = np.asarray(nodes, dtype=float)
        velocities = (np.zeros_like(positions) if lost or previous is None
                      else (positions - previous.positions) / self._period)
        overextended = bool(not lost and np.linalg.norm(positions[0] - positions[-1]) >= self.d_L)
        status = Status(perception_lost=lost, overextended=overextended, speed_clipped=clipped)
        qd = np.zeros(N_JOINTS) if previous is None else (q - previous.joint_positions) / self._period
        self._last = Observation(positions=positions, velocities=velocities, joint_positions=q, joint_velocities=qd,
                                 command=np.zeros(N_JOINTS) if command is None else command,
                                 time=time.monotonic() - self._t0, status=status, end_gap=0.0)
        return self._last

    def step(self, command: np.ndarray) -> Observation:
        u = np.asarray(command, dtype=float)
        try:
            left_u, right_u = split_arms(u)
            sent = np.concatenate([self.left.command(left_u), self.right.command(right_u)])
        except SafetyStop:
            self.stop()
            raise
        self._deadline = max(self._deadline + self._period, time.monotonic())
        self._wait(max(0.0, self._deadline - time.monotonic()))
        return self.observe(sent, clipped=bool(self.left.last_clipped or self.right.last_clipped))

    def stop(self) -> None:
        self.left.stop()
        self.right.stop()
