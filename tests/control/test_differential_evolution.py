from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from dloshape import ConfigError
from dloshape.control import (
    MPC,
    DEConfig,
    MPCConfig,
    OnlineLearner,
    differential_evolution,
    interpolation_matrix,
    resample_nodes,
)
from dloshape.control.cost import end_span, mpc_cost, shape_rmse
from dloshape.control.mpc import ExactCheck
from dloshape.control.online import OnlineConfig
from dloshape.control.stability import spectral_radius
from dloshape.models import ModelSpec, build_model


def test_shape_rmse_is_root_mean_of_squared_node_distances() -> None:
    target = torch.zeros(4, 3)
    pos = torch.tensor([[3.0, 4.0, 0.0], [0, 0, 0], [0, 0, 0], [0, 0, 0]])  # one node 5 m off
    assert float(shape_rmse(pos, target)) == pytest.approx(np.sqrt(25 / 4))


def test_stretch_penalty_is_added_once() -> None:
    target = torch.zeros(2, 3)
    preds = torch.zeros(2, 3, 2, 3)
    preds[1, :, 1, 0] = 1.0  # candidate 1: nodes 1 m apart at every step
    cost = mpc_cost(preds, target, stretch_threshold=0.9, stretch_penalty=10.0)
    assert float(cost[0]) == 0.0
    assert float(cost[1]) == pytest.approx(3 * np.sqrt(0.5) + 10.0)


def test_end_span_is_the_distance_between_the_end_nodes() -> None:
    pos = torch.zeros(2, 4, 3)
    pos[1, -1] = torch.tensor([3.0, 4.0, 0.0])
    assert end_span(pos).tolist() == [0.0, 5.0]


def test_the_costs_take_numpy_arrays_as_they_take_tensors() -> None:
    g = torch.Generator().manual_seed(0)
    preds, target = torch.randn(7, 3, 5, 6, generator=g), torch.randn(5, 3, generator=g)
    span = end_span(preds)
    expected = mpc_cost(preds, target, 3.0, 1.0, span)
    assert 0 < int((span >= 3.0).any(-1).sum()) < 7  # some candidates pay the penalty, some do not
    got = mpc_cost(preds.numpy(), target.numpy(), 3.0, 1.0, end_span(preds.numpy()))
    assert isinstance(got, np.ndarray)
    np.testing.assert_allclose(got, expected.numpy(), rtol=1e-6)
    np.testing.assert_allclose(end_span(preds.numpy()), span.numpy(), rtol=1e-6)
    np.testing.assert_allclose(shape_rmse(preds.numpy(), target.numpy()), shape_rmse(preds, target).numpy(),
                               rtol=1e-6)


def test_de_finds_the_minimum_inside_the_box() -> None:
    opt = np.array([0.2, -0.1, 0.05])
    calls = []

    def objective(x: np.ndarray) -> np.ndarray:
        calls.append(len(x))
        return ((x - opt) ** 2).sum(1)

    cfg = DEConfig(population=20, generations=60)
    res = differential_evolution(objective, -0.3 * np.ones(3), 0.3 * np.ones(3), cfg, np.random.default_rng(0))
    np.testing.assert_allclose(res.x, opt, atol=1e-3)
    assert res.evaluations == 20 * 61 and all(c == 20 for c in calls)  # one batched call per generation
    assert res.history == sorted(res.history, reverse=True)  # elitist: never gets worse
    edge = differential_evolution(lambda x: -x.sum(1), -np.ones(2), np.ones(2), cfg, np.random.default_rng(1))
    assert np.all(edge.x <= 1.0) and edge.x.sum() > 1.9


def test_de_warm_start_and_determinism() -> None:
    cfg = DEConfig(population=8, generations=0)
    res = differential_evolution(lambda x: (x ** 2).sum(1), -np.ones(2), np.ones(2), cfg, np.random.default_rng(0),
                                 initial=np.zeros((1, 2)))
    assert res.cost == 0.0  # the warm start is evaluated and kept
    runs = [differential_evolution(lambda x: np.abs(x).sum(1), -np.ones(4), np.ones(4), DEConfig(),
                                   np.random.default_rng(5)) for _ in range(2)]
    a, b = runs
    assert np.array_equal(a.x, b.x)


class _Clock:
    """A fake clock for DE's deadline: each scored population takes ``cost`` seconds."""

    def __init__(self, cost: float):
        self.now, self.cost, self.calls = 100.0, cost, 0

    def __call__(self) -> float:
        return self.now

    def objective(self, x: np.ndarray) -> np.ndarray:
        self.now += self.cost
        self.calls += 1
        return (x ** 2).sum(-1)


def test_de_with_a_deadline_runs_the_generations_that_fit(monkeypatch: pytest.MonkeyPatch) -> None:
    """A deadline 45 ms away, 10 ms per population: the initial one and 3 generations (a fourth
    would end at 50 ms), on the same path as the run without a deadline up to there."""
    import sys

    clock = _Clock(0.010)  # (the module: dloshape.control's differential_evolution is the function)
    monkeypatch.setattr(sys.modules["dloshape.control.differential_evolution"], "_clock", clock)
    config = DEConfig(population=8, generations=10)
    lower, upper = -np.ones(3), np.ones(3)
    timed = differential_evolution(clock.objective, lower, upper, config, np.random.default_rng(0),
                                   deadline=100.045)
    assert len(timed.history) == 4 and clock.calls == 4 and clock.now <= 100.045
    full = differential_evolution(lambda x: (x ** 2).sum(-1), lower, upper, dataclasses.replace(config, generations=3),
                                  np.random.default_rng(0))
    np.testing.assert_array_equal(timed.x, full.x)
    late = differential_evolution(clock.objective, lower, upper, config, np.random.default_rng(0), deadline=clock.now)
    assert len(late.history) == 1  # past the deadline already: the initial population only


def test_de_draws_what_textbook_de_rand_1_bin_draws() -> None:
    # Every published MPC decision depends on DE's random stream: the run must stay the plain
    # DE/rand/1/bin below (partners from rng.permutation, then the crossover mask and its forced
    # gene), trial for trial.
    cfg, lo, hi = DEConfig(population=9, generations=6), -np.ones(3), np.ones(3)
    trials: list[np.ndarray] = []

    def objective(x: np.ndarray) -> np.ndarray:
        trials.append(x.copy())
        return _wavy(x)

    result = differential_evolution(objective, lo, hi, cfg, np.random.default_rng(3))
    rng, p = np.random.default_rng(3), cfg.population
    pop = rng.uniform(lo, hi, size=(p, 3))
    cost = _wavy(pop)
    expected = [pop.copy()]
    for _ in range(cfg.generations):
        r = np.array([rng.permutation(p - 1)[:3] for _ in range(p)])
        r = r + (r >= np.arange(p)[:, None])
        mutant = np.clip(pop[r[:, 0]] + cfg.mutation * (pop[r[:, 1]] - pop[r[:, 2]]), lo, hi)
        cross = rng.random((p, 3)) < cfg.crossover
        cross[np.arange(p), rng.integers(0, 3, p)] = True
        trial = np.where(cross, mutant, pop)
        expected.append(trial.copy())
        better = _wavy(trial) <= cost
        pop[better], cost[better] = trial[better], _wavy(trial)[better]
    assert len(trials) == len(expected)
    for got, want in zip(trials, expected, strict=True):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(result.x, pop[np.argmin(cost)])


def _wavy(x: np.ndarray) -> np.ndarray:
    return np.sin(3 * x).sum(1) + 0.5 * (x ** 2).sum(1)


@pytest.mark.parametrize("seed", range(4))
def test_de_with_an_exact_check_takes_the_exact_objectives_path(seed: int) -> None:
    # An approximation off by up to `bound` (deterministic, like rounding) decides some comparisons
    # otherwise; with the exact check, the run is the exact objective's, step for step.
    bound = 0.02
    cfg = DEConfig(population=16, generations=15)
    lo, hi = -2 * np.ones(3), 2 * np.ones(3)
    exact_calls: list[int] = []

    def approx(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return _wavy(x) + bound * np.sin(1e4 * x[:, 0]), np.full(len(x), bound)

    def exact(x: np.ndarray) -> np.ndarray:
        exact_calls.append(len(x))
        return _wavy(x)

    reference = differential_evolution(_wavy, lo, hi, cfg, np.random.default_rng(seed))
    checked = differential_evolution(approx, lo, hi, cfg, np.random.default_rng(seed), exact=exact)
    plain = differential_evolution(lambda x: approx(x)[0], lo, hi, cfg, np.random.default_rng(seed))
    np.testing.assert_array_equal(checked.x, reference.x)
    assert abs(checked.cost - reference.cost) <= checked.cost_bound  # the best is scored again only if it has rivals
    # at most one call per generation, and one at the end
    assert checked.exact_evaluations == sum(exact_calls) and 0 < len(exact_calls) <= cfg.generations + 1
    assert checked.exact_evaluations < checked.evaluations / 2  # only the close calls
    # Without the check the same seed goes elsewhere (or the test's approximation is too kind).
    assert not np.array_equal(plain.x, reference.x)


@pytest.mark.parametrize("case", ["nan", "plateau"])
def test_de_keeps_des_rule_for_the_last_generations_pairs(case: str) -> None:
    # The last generation's close pairs: the survivor must be DE's, a parent whose exact cost is NaN
    # is never replaced, and equal costs go to the first member, as in a population.
    def exact(x: np.ndarray) -> np.ndarray:
        if case == "nan":
            return np.where(x[:, 0] > 0, np.nan, 1 + x[:, 0])
        return np.floor(4 * x[:, 0])

    def approx(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return exact(x), np.full(len(x), 0.1 if case == "nan" else 0.5)  # the bounds hold

    cfg = DEConfig(population=4, generations=1)
    compared = 0
    for seed in range(40):
        args = (-np.ones(1), np.ones(1), cfg)
        try:
            reference = differential_evolution(exact, *args, np.random.default_rng(seed))
        except ConfigError:  # every candidate NaN: the checked run must refuse too
            with pytest.raises(ConfigError, match="NaN for every candidate"):
                differential_evolution(approx, *args, np.random.default_rng(seed), exact=exact)
            continue
        checked = differential_evolution(approx, *args, np.random.default_rng(seed), exact=exact)
        np.testing.assert_array_equal(checked.x, reference.x, err_msg=f"seed {seed}")
        assert checked.cost == reference.cost
        np.testing.assert_array_equal(checked.history[-1], reference.history[-1])  # (NaN where both are)
        compared += 1
    assert compared >= 20


def test_de_ends_where_the_exact_run_ends_when_last_generation_parents_are_nan() -> None:
    # A NaN parent keeps its place (DE's rule), so its trial's upper bound says nothing about the
    # survivor: it must not decide which candidates may be the best. Errors within the bound
    # (deterministic, like rounding), NaN where the exact cost is NaN.
    import zlib

    centre = np.array([0.3, -0.2, 0.1])

    def exact(x: np.ndarray) -> np.ndarray:
        return np.where(x[:, 0] > 0.5, np.nan, ((x - centre) ** 2).sum(1))

    def approx(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        noise = np.array([zlib.crc32(row.tobytes()) / 2 ** 31 - 1 for row in x])
        return exact(x) + 0.3 * noise, np.full(len(x), 0.3)

    args = (-np.ones(3), np.ones(3), DEConfig(population=12, generations=1))
    for seed in range(200):
        try:
            reference = differential_evolution(exact, *args, np.random.default_rng(seed))
        except ConfigError:
            continue
        checked = differential_evolution(approx, *args, np.random.default_rng(seed), exact=exact)
        np.testing.assert_array_equal(checked.x, reference.x, err_msg=f"seed {seed}")


def test_de_with_an_exact_check_settles_ties_at_the_bound_and_nan() -> None:
    # Costs on a grid of 1/8 and errors of exactly +-1/16 (all exact in binary): two tied candidates
    # can look 1/8 apart, their bounds' sum, and must still be settled; a NaN approximation is unsure.
    cfg = DEConfig(population=12, generations=20)
    lo, hi = -2 * np.ones(2), 2 * np.ones(2)

    def grid(x: np.ndarray) -> np.ndarray:
        return np.floor(8 * _wavy(x)) / 8

    def approx(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cost = grid(x) + np.where(np.sin(1e4 * x[:, 1]) > 0, 1, -1) / 16
        cost[x[:, 0] > 1.5] = np.nan
        return cost, np.full(len(x), 1 / 16)

    for seed in range(6):
        reference = differential_evolution(grid, lo, hi, cfg, np.random.default_rng(seed))
        checked = differential_evolution(approx, lo, hi, cfg, np.random.default_rng(seed), exact=grid)
        np.testing.assert_array_equal(checked.x, reference.x)
        assert not np.isnan(checked.cost)


def test_de_refuses_malformed_costs_and_bounds() -> None:
    cfg = DEConfig(population=4, generations=1)
    lo, hi = -np.ones(2), np.ones(2)

    def run(objective, exact=None):  # type: ignore[no-untyped-def]
        return differential_evolution(objective, lo, hi, cfg, np.random.default_rng(0), exact=exact)

    def square(x: np.ndarray) -> np.ndarray:
        return (x ** 2).sum(1)

    with pytest.raises(ConfigError, match=r"\(costs, error bounds\)"):
        run(square, exact=square)
    with pytest.raises(ConfigError, match="pass the exact objective"):
        run(lambda x: (square(x), 0.1))
    with pytest.raises(ConfigError, match="one cost per candidate"):
        run(lambda x: 1.0)
    for bad in (np.nan, -0.1):
        with pytest.raises(ConfigError, match="error bounds must be >= 0"):
            run(lambda x, b=bad: (square(x), b), exact=square)
    with pytest.raises(ConfigError, match="the exact objective must return one cost per candidate"):
        run(lambda x: (square(x), 10.0), exact=lambda x: np.zeros(len(x) + 1))
    with pytest.raises(ConfigError, match="NaN for every candidate"):
        run(lambda x: np.full(len(x), np.nan))


def _straight(n: int) -> np.ndarray:
    s = (np.arange(n) + 0.5) / n
    return np.stack([s, 2 * s, np.zeros(n)], axis=1)


@pytest.mark.parametrize("method", ["index", "arclength"])
def test_interpolation_of_a_straight_cable(method: str) -> None:
    out = resample_nodes(_straight(12), 24, method)
    assert out.shape == (24, 3)
    if method == "arclength":
        np.testing.assert_allclose(out, _straight(24), atol=1e-12)  # exact for dloshape's node convention
    else:
        np.testing.assert_allclose(out[[0, -1]], _straight(12)[[0, -1]], atol=1e-12)  # Eq. 8 keeps the end nodes
    np.testing.assert_allclose(interpolation_matrix(12, 24, method) @ _straight(12), out, atol=1e-12)
    np.testing.assert_allclose(resample_nodes(_straight(28), 28, method), _straight(28))


def test_index_interpolation_is_eq8() -> None:
    x = np.arange(5, dtype=float)[:, None].repeat(3, 1)  # node values 0..4
    out = resample_nodes(x, 9, "index")
    np.testing.assert_allclose(out[:, 0], np.linspace(0, 4, 9))


def test_arclength_follows_uneven_spacing() -> None:
    x = np.array([[0.0, 0, 0], [0.1, 0, 0], [1.0, 0, 0]])  # the middle node is close to the first
    idx, arc = resample_nodes(x, 5, "index"), resample_nodes(x, 5, "arclength")
    assert idx[2, 0] == pytest.approx(0.1)  # index-based: the middle target node is the middle source node
    assert arc[2, 0] == pytest.approx(0.5, abs=0.05)  # arc length: halfway along the cable
    with pytest.raises(ConfigError, match="method"):
        resample_nodes(x, 5, "spline")


class _LinearCell:
    """A toy model: every node moves by B @ U per step (B maps the 12 commands to x, y, z)."""

    def __init__(self) -> None:
        self.b = torch.zeros(3, 12)
        self.b[0, 0], self.b[1, 1], self.b[2, 2] = 0.05, 0.05, 0.05

    def __call__(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        return states[:, -1] + (commands[:, -1] @ self.b.T)[:, None, :]


def test_mpc_moves_towards_the_target_within_the_bound() -> None:
    cell = _LinearCell()
    target = _straight(6) + np.array([0.01, -0.01, 0.0])
    mpc = MPC(cell, 2, target, stretch_threshold=10.0, config=MPCConfig(command_bound=0.3))
    states = np.repeat(_straight(6)[None], 2, axis=0)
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
    mpc = MPC(_LinearCell(), 2, _straight(6), 10.0)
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
        MPC(_LinearCell(), 2, _straight(6), 10.0, to_cost_nodes=np.eye(5))
    mapped = MPC(_LinearCell(), 2, _straight(6), 10.0, to_cost_nodes=np.ones((6, 4)) / 4)
    with pytest.raises(ConfigError, match="must have 4 nodes"):
        mapped.step(np.zeros((2, 6, 3)), np.zeros((1, 12)))


def _small_model() -> torch.nn.Module:
    torch.manual_seed(0)
    return build_model(ModelSpec("timeseries", "pos", 2, 6, hidden=8, layers=1)).eval()


def test_online_learning_moves_only_the_head_and_resets() -> None:
    model = _small_model()
    frozen = {k: v.clone() for k, v in model.state_dict().items() if not k.startswith("head.")}
    learner = OnlineLearner(model, OnlineConfig(lr=1e-2))
    head0 = model.head.weight.detach().clone()
    rng = np.random.default_rng(0)
    for _ in range(3):
        r = learner.update(rng.normal(size=(2, 6, 3)), rng.normal(size=(2, 12)), rng.normal(size=(6, 3)))
        assert not r.restored and np.isfinite(r.loss)
    assert (model.head.weight - head0).abs().max() > 0
    for k, v in model.state_dict().items():
        if not k.startswith("head."):
            assert torch.equal(v, frozen[k]), k
    learner.reset()
    assert torch.equal(model.head.weight, head0)


def test_online_learning_guards_against_divergence() -> None:
    model = _small_model()
    learner = OnlineLearner(model, OnlineConfig(lr=1e-3))
    rng = np.random.default_rng(0)
    for _ in range(6):
        learner.update(rng.normal(size=(2, 6, 3)), rng.normal(size=(2, 12)), rng.normal(size=(6, 3)))
    good = model.head.weight.detach().clone()
    r = learner.update(rng.normal(size=(2, 6, 3)), rng.normal(size=(2, 12)), np.full((6, 3), 1e6))
    assert r.restored and r.reason == "exploding residual" and learner.restorations == 1
    assert torch.equal(model.head.weight, good)
    r = learner.update(rng.normal(size=(2, 6, 3)), rng.normal(size=(2, 12)), np.full((6, 3), np.nan))
    assert r.restored and r.reason == "non-finite residual"


def test_spectral_radius_of_a_model_that_holds_its_state_is_one() -> None:
    model = _small_model()
    with torch.no_grad():
        model.head.weight.zero_()
        model.head.bias.zero_()
    radius = spectral_radius(model, _straight(6), np.zeros((3, 12)))
    np.testing.assert_allclose(radius, 1.0, atol=1e-6)  # f(X) = X_{k-1}: J = I


def test_spectral_radius_matches_finite_differences() -> None:
    model = _small_model()
    x = _straight(6).astype(np.float32)
    u = np.full(12, 0.1, np.float32)
    eps = 1e-3
    base = model(torch.tensor(x).expand(1, 2, 6, 3), torch.tensor(u).expand(1, 2, 12))[0].detach().numpy().ravel()
    jac = np.zeros((18, 18))
    for i in range(18):
        xp = x.ravel().copy()
        xp[i] += eps
        st = torch.tensor(xp.reshape(6, 3)).expand(1, 2, 6, 3)
        jac[:, i] = (model(st, torch.tensor(u).expand(1, 2, 12))[0].detach().numpy().ravel() - base) / eps
    expected = np.abs(np.linalg.eigvals(jac)).max()
    assert spectral_radius(model, x, u[None])[0] == pytest.approx(expected, rel=2e-2)


@pytest.mark.parametrize("stretched", [False, True])
def test_an_mpc_with_an_exact_check_decides_as_the_exact_model(stretched: bool) -> None:
    # A model whose predictions are off by at most c per coordinate (deterministic, as rounding
    # is): over a horizon of one step, its cost is off by at most c sqrt(3) and its span by twice that.
    model = _small_model()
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
        states = np.repeat(_straight(6)[None], 2, axis=0) + rng.normal(0, 0.01, (2, 6, 3))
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
    states = np.repeat(_straight(6)[None], 3, axis=0) + rng.normal(0, 0.01, (3, 6, 3))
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
