"""The MPC: its plan shapes (move blocking, "move, then stop", the settle cost), its steps towards a
target, its input checks, its exact check and its NumPy and tensor scoring paths."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from dloshape.control.cost import settle_cost, shape_rmse
from dloshape.control.differential_evolution import DEConfig
from dloshape.control.interpolate import interpolation_matrix, resample_nodes
from dloshape.control.mpc import MPC, ExactCheck, MPCConfig
from dloshape.errors import ConfigError
from dloshape.models import ModelSpec, build_model
from tests.control.toys import small_model, straight_nodes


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


class _LinearCell:
    """A toy model: every node moves by B @ U per step (B maps the 12 commands to x, y, z)."""

    def __init__(self) -> None:
        self.b = torch.zeros(3, 12)
        self.b[0, 0], self.b[1, 1], self.b[2, 2] = 0.05, 0.05, 0.05

    def __call__(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        return states[:, -1] + (commands[:, -1] @ self.b.T)[:, None, :]


def test_mpc_moves_towards_the_target_within_the_bound() -> None:
    cell = _LinearCell()
    target = straight_nodes(6) + np.array([0.01, -0.01, 0.0])
    mpc = MPC(cell, 2, target, stretch_threshold=10.0, config=MPCConfig(command_bound=0.3))
    states = np.repeat(straight_nodes(6)[None], 2, axis=0)
    u = mpc.step(states, np.zeros((1, 12)))
    assert np.abs(u).max() <= 0.3 + 1e-12
    assert u[0] > 0.05 and u[1] < -0.05  # pushes x up, y down
    before = np.sqrt(((states[-1] - target) ** 2).sum(-1).mean())
    after = np.sqrt(((cell(torch.tensor(states[None], dtype=torch.float32),
                           torch.tensor(np.stack([np.zeros(12), u])[None], dtype=torch.float32))[0].numpy()
                      - target) ** 2).sum(-1).mean())
    assert after < before
    seq = MPC(cell, 2, target, 10.0, MPCConfig(blocks=3, horizon=3))
    assert seq.dim == 36 and seq.step(states, np.zeros((1, 12))).shape == (12,)


def test_mpc_input_errors() -> None:
    mpc = MPC(_LinearCell(), 2, straight_nodes(6), 10.0)
    with pytest.raises(ConfigError, match="NaN"):
        mpc.step(np.full((2, 6, 3), np.nan), np.zeros((1, 12)))
    with pytest.raises(ConfigError, match="target"):
        MPC(_LinearCell(), 2, np.zeros((6, 2)), 10.0)
    # a target of another node count would broadcast against the predictions: refused
    with pytest.raises(ConfigError, match="must have 6 nodes"):
        mpc.step(np.zeros((2, 5, 3)), np.zeros((1, 12)))
    with pytest.raises(ConfigError, match="must have 1 nodes"):
        MPC(_LinearCell(), 2, np.zeros((1, 3)), 10.0).step(np.zeros((2, 6, 3)), np.zeros((1, 12)))
    with pytest.raises(ConfigError, match=r"to_cost_nodes must be a \(6, n_model\)"):
        MPC(_LinearCell(), 2, straight_nodes(6), 10.0, to_cost_nodes=np.eye(5))
    mapped = MPC(_LinearCell(), 2, straight_nodes(6), 10.0, to_cost_nodes=np.ones((6, 4)) / 4)
    with pytest.raises(ConfigError, match="must have 4 nodes"):
        mapped.step(np.zeros((2, 6, 3)), np.zeros((1, 12)))


@pytest.mark.parametrize("stretched", [False, True])
def test_an_mpc_with_an_exact_check_decides_as_the_exact_model(stretched: bool) -> None:
    # A model whose predictions are off by at most c per coordinate (deterministic, as rounding
    # is): over a horizon of one step, its cost is off by at most c sqrt(3) and its span by twice that.
    model = small_model()
    c = 2e-3

    def exact(states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return model(states, commands)

    def approx(states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        out = exact(states, commands)
        return out + c * torch.sin(1e4 * out)

    rng = np.random.default_rng(0)
    config = MPCConfig(horizon=1, command_bound=0.5)
    same = plain_same = 0
    for k in range(6):
        states = np.repeat(straight_nodes(6)[None], 2, axis=0) + rng.normal(0, 0.01, (2, 6, 3))
        target = states[-1] + rng.normal(0, 0.05, (6, 3))
        # stretched: d_L at the cable's present span, so the penalty splits the population
        span = float(np.linalg.norm(states[-1, 0] - states[-1, -1]))
        threshold = span if stretched else 10.0
        check = ExactCheck(exact, cost_error=c * np.sqrt(3), span_error=2 * c * np.sqrt(3) / threshold)
        past = rng.normal(0, 0.1, (1, 12))
        decided = [MPC(p, 2, target, threshold, dataclasses.replace(config, seed=k), check=ch).step(states, past)
                   for p, ch in ((exact, None), (approx, check), (approx, None))]
        same += np.array_equal(decided[0], decided[1])
        plain_same += np.array_equal(decided[0], decided[2])
    assert same == 6
    assert plain_same < 6  # without the check the approximation decides otherwise somewhere


@pytest.mark.parametrize("mapped", [False, True])
def test_the_mpc_scores_a_population_alike_from_numpy_and_from_tensors(mapped: bool) -> None:
    # The fast path rolls a population out from NumPy (rollout_population) and the MPC scores it
    # in NumPy; a predictor without that entry takes the tensor path, here through the same kernel.
    from dloshape.models.fast import FastTimeSeries

    model = build_model(ModelSpec("timeseries", "pos", 3, 6, hidden=16)).eval()
    fast = FastTimeSeries(model)
    if fast.backend != "native":
        pytest.skip("no C compiler: no population rollouts")

    class TensorsOnly:
        def __call__(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
            return fast(states, commands)

        def rollout(self, states: torch.Tensor, commands: torch.Tensor, horizon: int) -> torch.Tensor | None:
            return fast.rollout(states, commands, horizon)

    rng = np.random.default_rng(0)
    states = np.repeat(straight_nodes(6)[None], 3, axis=0) + rng.normal(0, 0.01, (3, 6, 3))
    to_cost = interpolation_matrix(6, 4) if mapped else None
    target = (resample_nodes(states[-1], 4) if mapped else states[-1]) + rng.normal(0, 0.05, (4 if mapped else 6, 3))
    s = torch.as_tensor(states, dtype=torch.float32)[None]
    past = torch.as_tensor(rng.normal(0, 0.1, (1, 2, 12)), dtype=torch.float32)
    candidates = rng.uniform(-0.3, 0.3, (32, 12))
    mpc = MPC(fast, 3, target, 1.0, to_cost_nodes=to_cost)
    # d_L at the median candidate's largest predicted span, so the stretch penalty splits the population
    threshold = float(np.median(mpc.costs_and_spans(s, past, candidates)[1].max(-1)))
    costs = [MPC(p, 3, target, threshold, to_cost_nodes=to_cost).evaluate(s, past, candidates)
             for p in (fast, TensorsOnly())]
    assert costs[0].dtype == costs[1].dtype == np.float64
    np.testing.assert_allclose(costs[0], costs[1], rtol=1e-6)
    tracking = MPC(fast, 3, target, np.inf, to_cost_nodes=to_cost).evaluate(s, past, candidates)
    assert 0 < int((costs[0] - tracking > 0.5).sum()) < 32
    # a history per candidate is no population: the tensor path takes it
    own = s.repeat(4, 1, 1, 1) + torch.linspace(0, 0.05, 4)[:, None, None, None]
    alike = [MPC(p, 3, target, threshold, to_cost_nodes=to_cost).evaluate(own, past.repeat(4, 1, 1), candidates[:4])
             for p in (fast, TensorsOnly())]
    np.testing.assert_allclose(alike[0], alike[1], rtol=1e-6)
    assert len(set(alike[0].round(6))) == 4


def test_an_exact_checks_bounds_are_finite_and_not_negative() -> None:
    with pytest.raises(ConfigError, match="error bounds"):
        ExactCheck(_LinearCell(), cost_error=-1.0)
    with pytest.raises(ConfigError, match="error bounds"):
        ExactCheck(_LinearCell(), span_error=float("nan"))
