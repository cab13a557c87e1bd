"""The controller protocol's wrappers: the stop-and-settle gate and the rate limit."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dloshape.control.controllers import (
    ApproachConfig,
    FinalApproach,
    RateLimit,
    SettleConfig,
    SettleGate,
    StepInput,
)
from dloshape.core import N_JOINTS, Observation, Status
from dloshape.errors import ConfigError


class _Constant:
    def __init__(self) -> None:
        self.last_solve_ms = 0.0
        self.steps = 0
        self.learned = 0

    def step(self, view: StepInput) -> np.ndarray:
        self.steps += 1
        return np.full(N_JOINTS, 0.1)

    def learn(self, states: np.ndarray, commands: np.ndarray, measured: np.ndarray) -> None:
        self.learned += 1


def _view(offset: float, speed: float) -> StepInput:
    n = 6
    positions = np.stack([np.linspace(0, 0.5, n), np.zeros(n), np.full(n, 0.3)], axis=1) + np.array([offset, 0, 0])
    velocities = np.tile([speed, 0.0, 0.0], (n, 1))
    z = np.zeros(N_JOINTS)
    obs = Observation(positions, velocities, z, z, z, 0.0, Status(), 0.0)
    return StepInput(np.zeros((2, n, 3)), np.zeros((1, N_JOINTS)), obs)


@pytest.mark.parametrize(("offset", "speed", "stops"), [
    (0.005, 0.0, True),    # on target: stop, let it settle
    (0.02, 0.05, True),    # near and still swinging: wait
    (0.02, 0.001, False),  # near and settled: move again
    (0.10, 0.05, False),   # far: move, however fast it swings
])
def test_settle_gate(offset: float, speed: float, stops: bool) -> None:
    inner = _Constant()
    target = _view(0.0, 0.0).observation.positions
    gate = SettleGate(inner, target, SettleConfig(on_target=0.01, near=0.03, speed=0.02))
    u = gate.step(_view(offset, speed))
    assert (not u.any()) == stops
    assert inner.steps == (0 if stops else 1) and gate.stopped == int(stops)
    gate.learn(np.zeros((2, 6, 3)), np.zeros((2, N_JOINTS)), np.zeros((6, 3)))
    assert inner.learned == 1  # the inner controller hears every step, gated or not


def test_settle_config_is_checked() -> None:
    with pytest.raises(ConfigError, match="settle"):
        SettleConfig(on_target=0.05, near=0.03)
    with pytest.raises(ConfigError, match="settle"):
        SettleConfig(speed=0.0)


class _Sequence:
    """Gives the commands of ``values`` in turn (each the same on every joint)."""

    def __init__(self, values: list[float]):
        self.values, self.last_solve_ms = list(values), 0.0

    def step(self, view: StepInput) -> np.ndarray:
        return np.full(N_JOINTS, self.values.pop(0))

    def learn(self, states: np.ndarray, commands: np.ndarray, measured: np.ndarray) -> None:
        pass


def test_rate_limit_ramps_starts_stops_and_reversals() -> None:
    wanted = [0.3, 0.3, 0.3, -0.3, -0.3, -0.3, -0.3, 0.0, 0.0, 0.0]
    limit = RateLimit(_Sequence(wanted), max_step=0.1)
    out = [limit.step(_view(0.0, 0.0))[0] for _ in wanted]
    np.testing.assert_allclose(out, [0.1, 0.2, 0.3, 0.2, 0.1, 0.0, -0.1, 0.0, 0.0, 0.0], atol=1e-12)
    assert np.abs(np.diff([0.0, *out])).max() <= 0.1 + 1e-12
    with pytest.raises(ConfigError, match="max_command_step"):
        RateLimit(_Sequence([]), max_step=0.0)


def _moves_x(states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
    """Every node moves along x by 0.05 x joint 0's command (a model whose J is known)."""
    step = torch.zeros_like(states[:, -1])
    step[..., 0] = 0.05 * commands[:, -1, None, 0]
    return states[:, -1] + step


def test_final_approach_hands_over_near_the_target_and_back() -> None:
    target = _view(0.0, 0.0).observation.positions
    mpc = _Constant()
    approach = FinalApproach(mpc, _moves_x, 2, target, target, ApproachConfig(enter=0.025, leave=0.04, speed=0.02))

    def at(offset: float, speed: float = 0.0) -> StepInput:
        view = _view(offset, speed)
        return StepInput(np.stack([view.observation.positions] * 2), view.past_commands, view.observation)

    approach.step(at(0.10))
    assert mpc.steps == 1 and approach.servo is None  # far: the MPC
    approach.step(at(0.02, speed=0.05))
    assert mpc.steps == 2 and approach.servo is None  # near but swinging: still the MPC
    u = approach.step(at(0.02))
    assert approach.servo is not None and mpc.steps == 2
    assert u[0] < 0 and np.abs(u[1:]).max() < 1e-6  # the servo moves joint 0 back towards the target, only it
    approach.step(at(0.035))
    assert approach.servo is not None and mpc.steps == 2  # between enter and leave: the servo keeps it
    approach.step(at(0.05))
    assert approach.servo is None and mpc.steps == 3 and approach.servo_steps == 2
    with pytest.raises(ConfigError, match="approach"):
        ApproachConfig(enter=0.05, leave=0.04)
