"""The MPC's plan shapes: move blocking, "move, then stop", and the settle cost."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from dloshape.control.cost import settle_cost, shape_rmse
from dloshape.control.differential_evolution import DEConfig
from dloshape.control.mpc import MPC, MPCConfig
from dloshape.errors import ConfigError


def _straight(n: int) -> np.ndarray:
    return np.stack([np.linspace(0.0, 0.5, n), np.zeros(n), np.full(n, 0.3)], axis=1)


def _integrator(states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
    """Every node moves by 0.1 x the first three joints' command: a cell whose shape is the integral
    of the commands, so that a plan's effect is known exactly."""
    return states[:, -1] + 0.1 * commands[:, -1, None, :3]


def test_move_blocking_lays_out_blocks_then_stops() -> None:
    config = MPCConfig(horizon=6, move_steps=3, blocks=2)
    mpc = MPC(_integrator, 1, _straight(4), 10.0, config)
    x = np.arange(24, dtype=float)[None]  # block 0: 0..11, block 1: 12..23
    seq = mpc._commands(x)[0]
    assert seq.shape == (6, 12)
    # 3 moving steps split as [2, 1]: the first block twice, the second once, then stopped
    np.testing.assert_array_equal(seq[0], x[0, :12])
    np.testing.assert_array_equal(seq[1], x[0, :12])
    np.testing.assert_array_equal(seq[2], x[0, 12:])
    assert not seq[3:].any()
    assert mpc.dim == 24
    held = MPC(_integrator, 1, _straight(4), 10.0, MPCConfig(horizon=4))._commands(x[:, :12])[0]
    assert (held == x[0, :12]).all()  # the paper's held command, over all of the horizon


def test_move_then_stop_plans_to_end_on_the_target() -> None:
    """With the arms stopped after the first step, the plan that ends on the target moves exactly
    the remaining distance in that step; a held command over the whole horizon overshoots it."""
    start = _straight(4)
    target = start + np.array([0.01, 0.0, 0.0])  # 0.1 x u = 0.01: u = 0.1 on joint 0
    config = MPCConfig(horizon=5, move_steps=1, terminal_weight=5.0)
    mpc = MPC(_integrator, 1, target, 10.0, config)
    u = mpc.step(start[None], np.zeros((0, 12)))
    assert u[0] == pytest.approx(0.1, abs=0.01)
    held = MPC(_integrator, 1, target, 10.0, MPCConfig(horizon=5)).step(start[None], np.zeros((0, 12)))
    assert held[0] < 0.06  # a held command reaches the target mid-horizon and passes it


def test_max_command_step_narrows_the_first_command_around_the_last() -> None:
    """The plan that ends on the target wants u = 0.1 on joint 0; from a last command of 0 and a
    step of at most 0.04, the MPC takes 0.04 there, and no joint leaves 0 +- 0.04."""
    start = _straight(4)
    target = start + np.array([0.01, 0.0, 0.0])
    config = MPCConfig(horizon=5, move_steps=1, terminal_weight=5.0)
    mpc = MPC(_integrator, 2, target, 10.0, config, max_command_step=0.04)
    u = mpc.step(np.stack([start, start]), np.zeros((1, 12)))
    assert u[0] == pytest.approx(0.04, abs=1e-3) and np.abs(u).max() <= 0.04 + 1e-12
    # around the last applied command (0.08); the stop after it ramps (u, then u - 0.04, ...), so the
    # plan that moves the 0.1 x 0.1 it needs is u = 0.07 (0.07 + 0.03)
    near = mpc.step(np.stack([start, start]), np.full((1, 12), 0.08))
    assert near[0] == pytest.approx(0.07, abs=0.01) and (near >= 0.04 - 1e-12).all()
    with pytest.raises(ConfigError, match="max_command_step"):
        MPC(_integrator, 2, target, 10.0, config, max_command_step=-1.0)
    # the plan is predicted as the rate limit applies it: from 0.08, a stop ramps down by 0.04 a step
    ramp = MPC(_integrator, 2, target, 10.0, MPCConfig(horizon=4, move_steps=2), max_command_step=0.04)
    ramp.step(np.stack([start, start]), np.full((1, 12), 0.08))
    seq = ramp._commands(np.full((1, 12), 0.1))[0, :, 0]
    np.testing.assert_allclose(seq, [0.1, 0.1, 0.06, 0.02])


def test_settle_cost_terms() -> None:
    target = _straight(4)
    preds = np.stack([target + 0.02, target + 0.01, target + 0.04])[None]  # (1, 3, 4, 3)
    np.testing.assert_allclose(settle_cost(preds, target, 2.0, 0.0), 2.0 * shape_rmse(preds[:, -1], target))
    step = np.sqrt(3) * 0.03  # the last step moves every node by 0.03 on each axis
    np.testing.assert_allclose(settle_cost(preds, target, 0.0, 1.0), [step])
    torch_cost = settle_cost(torch.tensor(preds), torch.tensor(target), 2.0, 1.0)
    np.testing.assert_allclose(torch_cost.numpy(), settle_cost(preds, target, 2.0, 1.0))


def _drifting(states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
    """The integrator with a bias: it predicts every node drifting 2 mm per step along x whatever
    the command, where the true cell stays put (a model's error at rest)."""
    return _integrator(states, commands) + torch.tensor([0.002, 0.0, 0.0], dtype=states.dtype)


def test_rest_speed_takes_a_drift_at_rest_as_the_model_s_bias() -> None:
    """On target and at rest, the biased model's plan works against its phantom drift (u = -0.02
    on joint 0, moving the true cell off target); offset-free at rest, it keeps the arms still. A
    cable that moves faster than rest_speed keeps the model's own free response."""
    target = _straight(4)
    at_rest = np.stack([target, target])  # M = 2: the last two states, the same
    config = MPCConfig(horizon=4, move_steps=1, terminal_weight=2.0, de=DEConfig(population=24, generations=20))
    biased = MPC(_drifting, 2, target, 10.0, config).step(at_rest, np.zeros((1, 12)))
    assert biased[0] == pytest.approx(-0.08, abs=0.02)  # 4 steps of 2 mm drift, undone by 0.1 x u
    rest = dataclasses.replace(config, rest_speed=0.05)
    still = MPC(_drifting, 2, target, 10.0, rest).step(at_rest, np.zeros((1, 12)))
    assert abs(still[0]) < 0.01
    moving = np.stack([target - [0.01, 0.0, 0.0], target])  # 1 cm in 0.05 s: 0.2 m/s, above 0.05
    fast = MPC(_drifting, 2, target, 10.0, rest).step(moving, np.zeros((1, 12)))
    plain = MPC(_drifting, 2, target, 10.0, config).step(moving, np.zeros((1, 12)))
    np.testing.assert_allclose(fast, plain)


def test_integral_action_removes_the_offset_of_a_biased_model() -> None:
    """Closed loop on the true integrator with the drifting model: without integral action the cell
    settles H x 2 mm off target (the plan pre-empts a drift that never comes); with it, on target."""
    target = _straight(4)
    base = MPCConfig(horizon=4, move_steps=1, terminal_weight=2.0, de=DEConfig(population=24, generations=20))

    def settled_error(config: MPCConfig) -> float:
        mpc = MPC(_drifting, 2, target, 10.0, config)
        states = [target - [0.02, 0.0, 0.0]] * 2
        u = np.zeros(12)
        for _ in range(40):
            u = mpc.step(np.stack(states[-2:]), u[None])
            states.append(states[-1] + 0.1 * u[None, :3])  # the true cell: 0.1 x u, no drift
        return float(shape_rmse(states[-1], target))

    assert settled_error(base) == pytest.approx(4 * 0.002, abs=0.002)
    assert settled_error(dataclasses.replace(base, integral_gain=0.3, integral_speed=1.0)) < 0.001


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"move_steps": 0}, "move_steps"), ({"move_steps": 6}, "move_steps"),
    ({"blocks": 6}, "blocks"), ({"move_steps": 2, "blocks": 3}, "blocks"),
    ({"terminal_weight": -1.0}, "terminal_weight"), ({"velocity_weight": float("inf")}, "velocity_weight"),
    ({"rest_speed": -0.1}, "rest_speed"), ({"rest_speed": float("nan")}, "rest_speed"),
    ({"integral_gain": 1.5}, "integral_gain"), ({"integral_limit": -0.01}, "integral_gain"),
    ({"step_budget_ms": 0.0}, "step_budget_ms"), ({"step_budget_ms": float("inf")}, "step_budget_ms"),
])
def test_plan_settings_are_checked(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        MPCConfig(horizon=5, **kwargs)
