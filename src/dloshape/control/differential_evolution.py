"""Differential evolution (DE/rand/1/bin) over a box, with a batched objective and warm starts.

The objective takes the whole population at once, ``(P, dim) -> (P,)``, so a generation is one
batched model call. Only trial vectors are evaluated; parents keep their known costs.

The loop (:func:`evolve`) asks a costs object for scores, survivors and the best: :class:`ExactCosts`
for one objective, :class:`CheckedCosts` where a fast approximate objective stands in for an exact
one (each cost with a bound on its error; the comparisons the bounds cannot settle go to the exact
objective, a few candidates at a time).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dloshape.errors import ConfigError

__all__ = ["CheckedCosts", "DEConfig", "DEResult", "ExactCosts", "differential_evolution", "evolve"]


@dataclass(frozen=True)
class DEConfig:
    """Settings of differential evolution.

    Attributes:
        population: P, candidates per generation (>= 4).
        generations: G, generations after the initial population.
        mutation: F, the differential weight.
        crossover: CR, the binomial crossover probability.
    """

    population: int = 32
    generations: int = 10
    mutation: float = 0.5
    crossover: float = 0.9

    def __post_init__(self) -> None:
        if self.population < 4:
            raise ConfigError(f"DE population must be >= 4, got {self.population}")
        if self.generations < 0:
            raise ConfigError(f"DE generations must be >= 0, got {self.generations}")
        if not 0 < self.mutation <= 2 or not 0 <= self.crossover <= 1:
            raise ConfigError("DE needs 0 < mutation <= 2 and 0 <= crossover <= 1")


@dataclass
class DEResult:
    """The best candidate ``x`` and its ``cost``; ``evaluations`` counts candidates scored (by the
    exact objective: ``exact_evaluations``, where one was given); ``history`` the best cost per
    generation. With an exact objective, ``cost`` may be the approximate one: where no other
    candidate could be the best, the best is not scored again, and ``cost_bound`` is its error bound
    (0 where it is exact)."""

    x: np.ndarray
    cost: float
    evaluations: int
    history: list[float]
    exact_evaluations: int = 0
    cost_bound: float = 0.0


_clock = time.perf_counter  # what a deadline is measured by (a test's fake clock stands in for it)

Objective = Callable[[np.ndarray], np.ndarray] | Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def _costs_of(values: object, n: int, what: str) -> np.ndarray:
    costs = np.asarray(values, dtype=float)
    if costs.shape != (n,):
        raise ConfigError(f"{what} must return one cost per candidate, shape ({n},), got {costs.shape}")
    return costs


class ExactCosts:
    """DE's costs from one objective: no error bounds, DE's own survivor rule."""

    settled = 0  # candidates scored again (none: the costs are exact)

    def __init__(self, objective: Objective):
        self.objective = objective

    def score(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Costs (P,) of candidates ``x (P, dim)``, and their error bounds (zeros)."""
        scored = self.objective(x)
        if isinstance(scored, tuple):
            raise ConfigError("the objective returns (costs, error bounds): pass the exact objective too")
        return _costs_of(scored, len(x), "the objective"), np.zeros(len(x))

    def survivors(self, trial: np.ndarray, trial_cost: np.ndarray, trial_bound: np.ndarray, pop: np.ndarray,
                  cost: np.ndarray, bound: np.ndarray) -> np.ndarray:
        """Where each trial replaces its parent: DE's rule, a trial no worse than its parent."""
        return trial_cost <= cost

    def best(self, pop: np.ndarray, cost: np.ndarray, bound: np.ndarray) -> tuple[np.ndarray, float, float]:
        """The best of the final population: its x, cost and cost bound."""
        if np.isnan(cost).all():
            raise ConfigError("the objective's cost is NaN for every candidate (a model that diverged?)")
        best = int(np.nanargmin(cost))
        return pop[best].copy(), float(cost[best]), float(bound[best])


class CheckedCosts(ExactCosts):
    """DE's costs from an approximate objective with error bounds, checked by the exact objective.

    ``approximate(x)`` gives ``(costs, bounds)``, each cost within its bound of ``exact(x)``'s. A
    trial and its parent closer than their bounds summed are both scored by ``exact`` before DE
    compares them, and at the end so are the candidates that may be the best, where there are
    several. DE's random draws do not depend on the costs, so wherever the bounds hold the run takes
    the exact objective's path and ends on its choice. ``settled`` counts the candidates scored again.
    """

    def __init__(self, approximate: Objective, exact: Callable[[np.ndarray], np.ndarray]):
        super().__init__(approximate)
        self.exact = exact
        self.settled = 0

    def score(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        scored = self.objective(x)
        if not isinstance(scored, tuple) or len(scored) != 2:
            raise ConfigError("with an exact objective, the objective must return (costs, error bounds)")
        bounds = np.broadcast_to(np.asarray(scored[1], dtype=float), (len(x),)).copy()
        if not (bounds >= 0).all():  # NaN fails too
            raise ConfigError("error bounds must be >= 0 (and not NaN)")
        return _costs_of(scored[0], len(x), "the objective"), bounds

    def settle(self, *groups: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]) -> None:
        """For each group ``(x, costs, bounds, which)``, score the candidates ``x[which]`` not yet
        exact with ``exact`` (one call for all groups; costs and bounds in place)."""
        picks = [which & (bounds > 0) for _, _, bounds, which in groups]
        n = sum(int(pick.sum()) for pick in picks)
        if n == 0:
            return
        chosen = np.concatenate([x[pick] for (x, *_), pick in zip(groups, picks, strict=True)])
        exact_costs = _costs_of(self.exact(chosen), n, "the exact objective")
        start = 0
        for (_, costs, bounds, _), pick in zip(groups, picks, strict=True):
            k = int(pick.sum())
            costs[pick], bounds[pick] = exact_costs[start:start + k], 0.0
            start += k
        self.settled += n

    def survivors(self, trial: np.ndarray, trial_cost: np.ndarray, trial_bound: np.ndarray, pop: np.ndarray,
                  cost: np.ndarray, bound: np.ndarray) -> np.ndarray:
        unsure = ~(np.abs(trial_cost - cost) > trial_bound + bound)  # NaN: unsure
        if unsure.any():
            self.settle((trial, trial_cost, trial_bound, unsure), (pop, cost, bound, unsure))
        return super().survivors(trial, trial_cost, trial_bound, pop, cost, bound)

    def best(self, pop: np.ndarray, cost: np.ndarray, bound: np.ndarray) -> tuple[np.ndarray, float, float]:
        top = cost + bound
        # those that may be the best (and approximate costs that came out NaN)
        contenders = np.isnan(cost) | (cost - bound <= (np.nanmin(top) if not np.isnan(top).all() else np.inf))
        if contenders.sum() > 1 or np.isnan(cost[contenders]).any():
            self.settle((pop, cost, bound, contenders))
        return super().best(pop, cost, bound)


def differential_evolution(objective: Objective, lower: np.ndarray, upper: np.ndarray,
                           config: DEConfig, rng: np.random.Generator,
                           initial: np.ndarray | None = None,
                           exact: Callable[[np.ndarray], np.ndarray] | None = None,
                           deadline: float | None = None) -> DEResult:
    """Minimise ``objective`` over the box [lower, upper].

    Args:
        objective: Batched: ``(P, dim)`` candidates -> ``(P,)`` costs.
        lower, upper: (dim,) bounds.
        config: DE settings.
        rng: Random generator (the only source of randomness).
        initial: Optional (K, dim) candidates placed in the first population (warm start); the
            rest is drawn uniformly in the box.
        exact: Optional: the exact objective, of which ``objective`` is then an approximation
            returning ``(costs, bounds)``, each cost within its bound of the exact one; the
            comparisons the bounds cannot settle go to ``exact`` (:class:`CheckedCosts`).
        deadline: Optional ``time.perf_counter()`` time to end by (an anytime solver): a generation
            starts only where one more, as long as the mean so far (the initial population
            counts as one), ends before it; the initial population is always scored. Where it
            stops the run early, the result depends on the machine's speed.
    """
    costs = ExactCosts(objective) if exact is None else CheckedCosts(objective, exact)
    return evolve(costs, lower, upper, config, rng, initial, deadline)


def evolve(costs: ExactCosts, lower: np.ndarray, upper: np.ndarray, config: DEConfig, rng: np.random.Generator,
           initial: np.ndarray | None = None, deadline: float | None = None) -> DEResult:
    """DE/rand/1/bin on ``costs`` (:class:`ExactCosts` or :class:`CheckedCosts`); the arguments are
    :func:`differential_evolution`'s."""
    began = _clock()
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    dim, p = lower.shape[0], config.population
    pop = rng.uniform(lower, upper, size=(p, dim))
    if initial is not None:
        init = np.clip(np.atleast_2d(initial), lower, upper)[:p]
        pop[: len(init)] = init
    cost, bound = costs.score(pop)
    evaluations = p
    history = [float(cost.min())]
    idx, others = np.arange(p), np.tile(np.arange(p - 1), (p, 1))
    for generation in range(config.generations):
        if deadline is not None:
            now = _clock()
            if now + (now - began) / (generation + 1) > deadline:
                break
        # Three distinct partners per member, none equal to the member itself: the first three of a
        # permutation of the others. Shuffling the rows of one array draws, row after row, what p
        # calls of rng.permutation(p - 1) draw, in one call.
        r = rng.permuted(others, axis=1)[:, :3]
        base, plus, minus = pop[(r + (r >= idx[:, None])).T]  # (3, p, dim): the partners of every member
        mutant = np.minimum(np.maximum(base + config.mutation * (plus - minus), lower), upper)
        cross = rng.random((p, dim)) < config.crossover
        cross[idx, rng.integers(0, dim, p)] = True  # at least one gene from the mutant
        trial = np.where(cross, mutant, pop)
        trial_cost, trial_bound = costs.score(trial)
        evaluations += p
        better = costs.survivors(trial, trial_cost, trial_bound, pop, cost, bound)
        np.copyto(pop, trial, where=better[:, None])
        np.copyto(cost, trial_cost, where=better)
        np.copyto(bound, trial_bound, where=better)
        history.append(float(cost.min()))
    x, best_cost, best_bound = costs.best(pop, cost, bound)
    return DEResult(x, best_cost, evaluations, history, costs.settled, best_bound)
