"""The model-free end servo: look-then-move on the arms' kinematics."""

from __future__ import annotations

import numpy as np
import pytest

from dloshape.control.ends import EndServo, EndServoConfig, GripperKinematics, end_features
from dloshape.errors import ConfigError


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


class FloatingGrippers:
    """Two free-flying grippers, each carrying two rigid nodes: the joint command is the two twists."""

    control_period = 0.05

    def __init__(self, points: np.ndarray, frames: np.ndarray, local: np.ndarray):
        self.points, self.frames, self.local = points.copy(), frames.copy(), local  # local (2, 2, 3)

    def grip_frames(self) -> tuple[np.ndarray, np.ndarray]:
        return self.points.copy(), self.frames.copy()

    def twist_to_command(self, twists: np.ndarray, *, limit_zone: float = 0.0) -> np.ndarray:
        return np.asarray(twists, dtype=float).reshape(12)

    def apply(self, command: np.ndarray) -> None:
        tw = command.reshape(2, 6) * self.control_period
        for k in range(2):
            self.points[k] += tw[k, :3]
            angle = float(np.linalg.norm(tw[k, 3:]))
            if angle > 0:
                self.frames[k] = _rotation(tw[k, 3:], angle) @ self.frames[k]

    def nodes(self) -> np.ndarray:  # node 0, node 1, ..., node n-2, node n-1 (4 nodes)
        world = self.points[:, None] + np.einsum("kij,knj->kni", self.frames, self.local)
        return np.stack([world[0, 0], world[0, 1], world[1, 1], world[1, 0]])


def test_end_features_read_each_end_outwards() -> None:
    x = np.array([[0.0, 0, 0], [0.02, 0, 0], [0.3, 0, 0], [0.32, 0, 0.01]])
    nodes, chords, lengths = end_features(x)
    np.testing.assert_allclose(nodes, [x[0], x[-1]])
    np.testing.assert_allclose(chords[0], [1, 0, 0])
    np.testing.assert_allclose(chords[1], np.array([-0.02, 0, -0.01]) / np.hypot(0.02, 0.01))
    np.testing.assert_allclose(lengths, [0.02, np.hypot(0.02, 0.01)])
    with pytest.raises(ConfigError, match="n >= 2"):
        end_features(np.zeros((1, 3)))


def test_the_servo_brings_rigid_ends_onto_the_target_and_does_not_turn_about_the_chord() -> None:
    local = np.array([[[0.0, 0, 0.01], [0.02, 0, 0.01]], [[0.0, 0, 0.01], [-0.02, 0, 0.01]]])
    cell = FloatingGrippers(np.array([[0.0, 0, 0.5], [0.4, 0, 0.5]]), np.stack([np.eye(3)] * 2), local)
    turned = np.stack([_rotation(np.array([0, 1.0, 0.2]), 0.4), _rotation(np.array([0.1, 0, 1.0]), -0.3)])
    goal = FloatingGrippers(np.array([[0.05, 0.03, 0.45], [0.38, -0.04, 0.52]]), turned, local).nodes()
    servo = EndServo(cell, goal, cell.nodes(), EndServoConfig(gain=0.3))
    assert isinstance(cell, GripperKinematics)
    assert np.abs(cell.nodes() - goal).max() > 0.03
    for _ in range(60):
        cell.apply(servo.step(cell.nodes(), np.zeros((4, 3))))
    # the end nodes and the chords' directions are the target's; rigid chords: the shape is the target's
    nodes, chords, _ = end_features(cell.nodes())
    goal_nodes, goal_chords, _ = end_features(goal)
    assert np.abs(nodes - goal_nodes).max() < 1e-6
    np.testing.assert_allclose(chords, goal_chords, atol=1e-6)


def test_the_servo_rereads_the_ends_only_when_the_cable_has_settled() -> None:
    local = np.array([[[0.0, 0, 0], [0.02, 0, 0]], [[0.0, 0, 0], [-0.02, 0, 0]]])
    cell = FloatingGrippers(np.array([[0.0, 0, 0.5], [0.4, 0, 0.5]]), np.stack([np.eye(3)] * 2), local)
    servo = EndServo(cell, cell.nodes(), cell.nodes(), EndServoConfig(min_steps=3, settle_time=0.5))
    assert servo.readings == 1
    moving = np.full((4, 3), 0.05)
    for _ in range(10):
        cell.apply(servo.step(cell.nodes(), moving))
    assert servo.readings == 1  # on target, but the cable swings: no reading
    for _ in range(3):  # a swing's turning points: the nodes stop for a step, between fast motion
        cell.apply(servo.step(cell.nodes(), np.zeros((4, 3))))
        for _ in range(5):
            cell.apply(servo.step(cell.nodes(), moving))
    assert servo.readings == 1
    for _ in range(9):  # 0.45 s at rest: not yet settle_time
        cell.apply(servo.step(cell.nodes(), np.zeros((4, 3))))
    assert servo.readings == 1
    cell.apply(servo.step(cell.nodes(), np.zeros((4, 3))))
    assert servo.readings == 2


def test_the_command_stays_within_epsilon_and_keeps_its_direction() -> None:
    local = np.array([[[0.0, 0, 0], [0.02, 0, 0]], [[0.0, 0, 0], [-0.02, 0, 0]]])
    cell = FloatingGrippers(np.array([[0.0, 0, 0.5], [0.4, 0, 0.5]]), np.stack([np.eye(3)] * 2), local)
    far = cell.nodes() + np.array([0.3, 0.0, 0.0])
    servo = EndServo(cell, far, cell.nodes(), EndServoConfig(command_bound=0.3))
    u = servo.step(cell.nodes(), np.zeros((4, 3)))
    assert np.abs(u).max() == pytest.approx(0.3)
    assert u[0] > 0 and u[6] > 0 and abs(u[1]) < 1e-12  # straight along +x, both grippers


def test_ends_holds_a_rigid_target_on_the_simulated_cell_without_a_model() -> None:
    from dloshape.experiments.harness import run_shape_trial
    from dloshape.experiments.hold_study import CANDIDATES
    from dloshape.experiments.presets import cable_named
    from dloshape.experiments.targets import rigid_target
    from dloshape.models import load_model
    from dloshape.pretrained import default_checkpoint

    cable = cable_named("original")
    made = rigid_target(cable, 2)
    run = run_shape_trial(load_model(default_checkpoint()), cable, made.positions, CANDIDATES["ends"], start=0,
                          target_joints=None, log=lambda _s: None)
    assert run.result.success and run.result.failure is None
    assert run.result.time_s < 10 and run.result.max_command_step <= 0.6 + 1e-9


def test_ends_refuses_a_cell_without_kinematics() -> None:
    from dloshape.control.loop import Method, TrialConfig, run_trial
    from dloshape.core import Observation
    from dloshape.models import load_model
    from dloshape.pretrained import default_checkpoint
    from dloshape.sim import DualArmCableEnv

    class Blind:  # a cell as run_trial needs it, and nothing more
        def __init__(self) -> None:
            self._env = DualArmCableEnv("original")
            self._env.reset()
            self.cable, self.n_nodes, self.control_period = self._env.cable, self._env.n_nodes, 0.05

        @property
        def last_observation(self) -> Observation | None:
            return self._env.last_observation

        def step(self, command: np.ndarray) -> Observation:
            return self._env.step(command)

        def stop(self) -> None:
            pass

    cell = Blind()
    start = cell.last_observation
    assert start is not None
    with pytest.raises(ConfigError, match="needs a cell that knows its arms' kinematics"):
        run_trial(cell, load_model(default_checkpoint()), start.positions, TrialConfig(method=Method.parse("ends")))


def test_the_default_is_the_end_servo_without_the_gate_and_the_mpc_keeps_its_own() -> None:
    from dloshape.control.loop import DEFAULT_METHOD, TrialConfig, default_trial
    from dloshape.control.mpc import HOLD_MPC
    from dloshape.demo import DEMO_METHOD, DEMO_METHODS

    assert DEFAULT_METHOD == "ends" and DEMO_METHOD == DEFAULT_METHOD and DEFAULT_METHOD in DEMO_METHODS
    ends = default_trial(time_limit=30.0)
    assert str(ends.method) == "ends" and ends.settle is None and ends.time_limit == 30.0
    mpc = default_trial("mpc")
    assert str(mpc.method) == "mpc" and mpc.settle == TrialConfig().settle and mpc.mpc == HOLD_MPC
    assert default_trial("ends", settle=TrialConfig().settle).settle is not None  # what is given wins


def test_a_bounded_acceleration_brakes_in_time_and_still_arrives() -> None:
    local = np.array([[[0.0, 0, 0.01], [0.02, 0, 0.01]], [[0.0, 0, 0.01], [-0.02, 0, 0.01]]])
    cell = FloatingGrippers(np.array([[0.0, 0, 0.5], [0.4, 0, 0.5]]), np.stack([np.eye(3)] * 2), local)
    goal = FloatingGrippers(np.array([[0.1, 0.05, 0.45], [0.45, -0.05, 0.55]]), np.stack([np.eye(3)] * 2),
                            local).nodes()
    servo = EndServo(cell, goal, cell.nodes(), EndServoConfig(max_acceleration=2.0, command_bound=0.3))
    commands, distances = [np.zeros(12)], [float(np.abs(cell.nodes() - goal).max())]
    for _ in range(200):
        commands.append(servo.step(cell.nodes(), np.zeros((4, 3))))
        cell.apply(commands[-1])
        distances.append(float(np.abs(cell.nodes() - goal).max()))
    u = np.array(commands)
    assert np.abs(np.diff(u, axis=0)).max() <= 2.0 * 0.05 + 1e-12  # 2 rad/s^2 at 20 Hz, reversals included
    assert np.abs(u).max() <= 0.3 + 1e-12 and np.abs(u).max() > 0.2  # it did speed up
    assert distances[-1] < 1e-4  # arrived, and braked in time: never farther from the goal than before
    assert (np.diff(distances) <= 1e-9).all()
    with pytest.raises(ConfigError, match="max_acceleration"):
        EndServoConfig(max_acceleration=0.0)
