"""What computes the commands in a trial: one :class:`Controller` protocol for every method.

``run_trial`` hands a controller what it may see at each control step (:class:`StepInput`) and,
after each applied command, what that command did (:meth:`Controller.learn`). The MPC, the Jacobian
servo and the oracle are wrapped here; :class:`SettleGate` wraps any of them with the stop-and-settle
rule.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from dloshape.control.cost import shape_rmse
from dloshape.control.ends import EndServo
from dloshape.control.judge import node_speed
from dloshape.control.mpc import MPC
from dloshape.control.online import OnlineLearner
from dloshape.control.servo import JacobianConfig, JacobianServo, JointServo
from dloshape.core import N_JOINTS, Observation
from dloshape.errors import ConfigError
from dloshape.models.fast import Predictor

__all__ = ["ApproachConfig", "Controller", "EndController", "FinalApproach", "JacobianController", "MPCController",
           "OracleController", "RateLimit", "SettleConfig", "SettleGate", "StepInput"]


@dataclass(frozen=True)
class StepInput:
    """What a controller sees at one control step.

    Attributes:
        states: (m, N_model, D) the last m model states, oldest first (in the model's node count).
        past_commands: (m - 1, 12) the commands applied after the first m - 1 of them.
        observation: The newest observation the controller has (with latency: K steps old; with
            noise: as seen), on the cell's own nodes.
    """

    states: np.ndarray
    past_commands: np.ndarray
    observation: Observation


class Controller(Protocol):
    """A trial's controller: ``step`` gives the command to apply now, ``learn`` hears what the last
    applied command did (the window of m states before the newest, their m commands, and the
    newest state), and ``last_solve_ms`` is the last step's compute."""

    last_solve_ms: float

    def step(self, view: StepInput) -> np.ndarray: ...

    def learn(self, states: np.ndarray, commands: np.ndarray, measured: np.ndarray) -> None: ...


class MPCController:
    """DE-MPC (:class:`~dloshape.control.mpc.MPC`), with online learning of the model's last layer
    where a learner is given (it refreshes the MPC's predictors after each update)."""

    def __init__(self, mpc: MPC, learner: OnlineLearner | None = None):
        self.mpc = mpc
        self.learner = learner
        self.last_solve_ms = 0.0

    def step(self, view: StepInput) -> np.ndarray:
        u = self.mpc.step(view.states, view.past_commands)
        self.last_solve_ms = self.mpc.last_solve_ms
        return u

    def learn(self, states: np.ndarray, commands: np.ndarray, measured: np.ndarray) -> None:
        if self.learner is not None:
            self.learner.update(states, commands, measured)


class JacobianController:
    """Jacobian servoing with Broyden updates (:class:`~dloshape.control.servo.JacobianServo`)."""

    def __init__(self, servo: JacobianServo):
        self.servo = servo
        self.last_solve_ms = 0.0

    def step(self, view: StepInput) -> np.ndarray:
        u = self.servo.step(view.states[-1][..., :3])
        self.last_solve_ms = self.servo.last_solve_ms
        return u

    def learn(self, states: np.ndarray, commands: np.ndarray, measured: np.ndarray) -> None:
        self.servo.learn(states[-1][..., :3], commands[-1], measured[..., :3])


class EndController:
    """The model-free end servo (:class:`~dloshape.control.ends.EndServo`)."""

    def __init__(self, servo: EndServo):
        self.servo = servo
        self.last_solve_ms = 0.0

    def step(self, view: StepInput) -> np.ndarray:
        u = self.servo.step(view.observation.positions, view.observation.velocities)
        self.last_solve_ms = self.servo.last_solve_ms
        return u

    def learn(self, states: np.ndarray, commands: np.ndarray, measured: np.ndarray) -> None:
        pass


class OracleController:
    """The joint servo to the target's recorded joints (:class:`~dloshape.control.servo.JointServo`)."""

    def __init__(self, servo: JointServo):
        self.servo = servo
        self.last_solve_ms = 0.0

    def step(self, view: StepInput) -> np.ndarray:
        u = self.servo.step(view.observation.joint_positions)
        self.last_solve_ms = self.servo.last_solve_ms
        return u

    def learn(self, states: np.ndarray, commands: np.ndarray, measured: np.ndarray) -> None:
        pass


@dataclass(frozen=True)
class SettleConfig:
    """The stop-and-settle rule (after Yu et al., IJRR 2024): the arms stop while the cable is on
    target, or while it swings near the target, so that the controller never chases the swing.

    Attributes:
        on_target: Metres: below this shape RMSE the arms stop (the cable settles where the grippers
            hold it).
        near: Metres: below this RMSE the arms also stop while the cable moves faster than ``speed``.
        speed: m/s, RMS over the nodes: "the cable still swings".
    """

    on_target: float = 0.012
    near: float = 0.03
    speed: float = 0.02

    def __post_init__(self) -> None:
        if not (0 <= self.on_target <= self.near < np.inf and 0 < self.speed < np.inf):
            raise ConfigError(f"settle needs 0 <= on_target <= near and speed > 0, got {self}")


class SettleGate:
    """Wraps a controller with the stop-and-settle rule of ``config`` for ``target`` (n_env, 3); the
    inner controller keeps learning from every step. ``stopped`` counts the steps it held the arms."""

    def __init__(self, inner: Controller, target: np.ndarray, config: SettleConfig):
        self.inner = inner
        self.target = np.asarray(target, dtype=float)
        self.config = config
        self.stopped = 0
        self.last_solve_ms = 0.0

    def step(self, view: StepInput) -> np.ndarray:
        start = time.perf_counter()
        obs = view.observation
        error = float(shape_rmse(obs.positions, self.target))
        speed = node_speed(obs.velocities)
        cfg = self.config
        if error < cfg.on_target or (error < cfg.near and speed > cfg.speed):
            self.stopped += 1
            self.last_solve_ms = 1000 * (time.perf_counter() - start)
            return np.zeros(N_JOINTS)
        u = self.inner.step(view)
        self.last_solve_ms = 1000 * (time.perf_counter() - start)
        return u

    def learn(self, states: np.ndarray, commands: np.ndarray, measured: np.ndarray) -> None:
        self.inner.learn(states, commands, measured)


class RateLimit:
    """Wraps a controller so that no joint's command changes by more than ``max_step`` rad/s from
    one control step to the next (from rest before the first): a stop becomes a ramp, a reversal
    takes several steps. The inner controller keeps learning from every step."""

    def __init__(self, inner: Controller, max_step: float):
        if not 0 < max_step < np.inf:
            raise ConfigError(f"max_command_step must be a positive number of rad/s, got {max_step}")
        self.inner = inner
        self.max_step = max_step
        self.last = np.zeros(N_JOINTS)
        self.last_solve_ms = 0.0

    @property
    def stopped(self) -> int:
        """The steps a stop-and-settle rule inside held the arms (0 where there is none)."""
        return int(getattr(self.inner, "stopped", 0))

    def step(self, view: StepInput) -> np.ndarray:
        u = self.inner.step(view)
        self.last_solve_ms = self.inner.last_solve_ms
        self.last = np.clip(u, self.last - self.max_step, self.last + self.max_step)
        return self.last.copy()

    def learn(self, states: np.ndarray, commands: np.ndarray, measured: np.ndarray) -> None:
        self.inner.learn(states, commands, measured)


@dataclass(frozen=True)
class ApproachConfig:
    """When the final approach takes over from the MPC (:class:`FinalApproach`).

    Attributes:
        enter: Metres: the Jacobian servo takes over once the shape RMSE is below this and the
            cable moves slower than ``speed``.
        leave: Metres: back to the MPC where the RMSE grows above this (``>= enter``).
        speed: m/s, RMS over the nodes: "the cable has settled".
        jacobian: The servo's gains (its J: the model's finite differences at the state where it
            takes over, refined by Broyden's update from the cell's own motion while it drives).
    """

    enter: float = 0.025
    leave: float = 0.04
    speed: float = 0.02
    jacobian: JacobianConfig = field(default_factory=JacobianConfig)

    def __post_init__(self) -> None:
        if not (0 < self.enter <= self.leave < np.inf and 0 < self.speed < np.inf):
            raise ConfigError(f"approach needs 0 < enter <= leave and speed > 0, got {self}")


class FinalApproach:
    """The MPC far from the target, a Jacobian servo on the cell's measured motion near it.

    Near the target the model's bias (about the tolerance there) decides where the MPC settles;
    the servo's J starts from the same model but is corrected by what the cable actually does, so
    its fixed point is the target itself. ``predict`` is the model's one-step predictor, ``history``
    its m, ``target`` (n_model, 3) the target in the model's nodes and ``target_env`` on the cell's.
    """

    def __init__(self, mpc: Controller, predict: Predictor, history: int, target: np.ndarray,
                 target_env: np.ndarray, config: ApproachConfig):
        self.mpc = mpc
        self.predict = predict
        self.history = history
        self.target = np.asarray(target, dtype=float)
        self.target_env = np.asarray(target_env, dtype=float)
        self.config = config
        self.servo: JacobianServo | None = None
        self.servo_steps = 0
        self.last_solve_ms = 0.0

    def step(self, view: StepInput) -> np.ndarray:
        start = time.perf_counter()
        obs = view.observation
        error = float(shape_rmse(obs.positions, self.target_env))
        speed = node_speed(obs.velocities)
        cfg = self.config
        if self.servo is not None and error > cfg.leave:
            self.servo = None
        if self.servo is None and error < cfg.enter and speed < cfg.speed:
            self.servo = JacobianServo(self.predict, self.history, self.target, view.states, cfg.jacobian)
        if self.servo is None:
            u = self.mpc.step(view)
            self.last_solve_ms = self.mpc.last_solve_ms
            return u
        self.servo_steps += 1
        u = self.servo.step(view.states[-1][..., :3])
        self.last_solve_ms = 1000 * (time.perf_counter() - start)
        return u

    def learn(self, states: np.ndarray, commands: np.ndarray, measured: np.ndarray) -> None:
        self.mpc.learn(states, commands, measured)
        if self.servo is not None:  # its J learns from its own commands only (the MPC's swing is not quasi-static)
            self.servo.learn(states[-1][..., :3], commands[-1], measured[..., :3])
