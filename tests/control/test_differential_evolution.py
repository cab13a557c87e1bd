"""DE/rand/1/bin over a batched objective, its deadline and its exact check
(``dloshape.control.differential_evolution``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dloshape import ConfigError
from dloshape.control import DEConfig, differential_evolution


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
