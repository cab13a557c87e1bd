"""Differential evolution (DE/rand/1/bin) over a box, with a batched objective and warm starts.

The objective takes the whole population at once, ``(P, dim) -> (P,)``, so a generation is one
batched model call. Only trial vectors are evaluated; parents keep their known costs.

A fast approximate objective can stand in for an exact one: it returns each cost with a bound on
its error, and the comparisons the bounds cannot settle go to the exact objective (a few candidates
at a time). DE's random draws do not depend on the costs, so wherever the bounds hold the run takes
the exact objective's path and ends on its choice.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dloshape.errors import ConfigError

__all__ = ["DEConfig", "DEResult", "differential_evolution"]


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
            returning ``(costs, bounds)``, each cost within its bound of the exact one. A trial and
            its parent closer than their bounds summed are both scored by ``exact`` before they are
            compared (in the last generation, only where one of the two may be the best: which
            one survives matters nowhere else), and at the end so are the candidates that may be
            the best, where there are several.
        deadline: Optional ``time.perf_counter()`` time to end by (an anytime solver): a generation
            starts only where one more, as long as the mean so far (the initial population
            counts as one), ends before it; the initial population is always scored. Where it
            stops the run early, the result depends on the machine's speed.
    """
    began = _clock()
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    dim, p = lower.shape[0], config.population
    pop = rng.uniform(lower, upper, size=(p, dim))
    if initial is not None:
        init = np.clip(np.atleast_2d(initial), lower, upper)[:p]
        pop[: len(init)] = init
    settled = 0

    def costs_of(values: object, n: int, what: str) -> np.ndarray:
        costs = np.asarray(values, dtype=float)
        if costs.shape != (n,):
            raise ConfigError(f"{what} must return one cost per candidate, shape ({n},), got {costs.shape}")
        return costs

    def score(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Costs of ``x`` and their error bounds (zero for an exact objective)."""
        scored = objective(x)
        if exact is None:
            if isinstance(scored, tuple):
                raise ConfigError("the objective returns (costs, error bounds): pass the exact objective too")
            return costs_of(scored, len(x), "the objective"), np.zeros(len(x))
        if not isinstance(scored, tuple) or len(scored) != 2:
            raise ConfigError("with an exact objective, the objective must return (costs, error bounds)")
        bounds = np.broadcast_to(np.asarray(scored[1], dtype=float), (len(x),)).copy()
        if not (bounds >= 0).all():  # NaN fails too
            raise ConfigError("error bounds must be >= 0 (and not NaN)")
        return costs_of(scored[0], len(x), "the objective"), bounds

    def settle(*groups: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]) -> None:
        """For each group ``(x, costs, bounds, which)``, score the candidates ``x[which]`` not yet
        exact with ``exact`` (one call for all groups; costs and bounds in place)."""
        nonlocal settled
        picks = [which & (bounds > 0) for _, _, bounds, which in groups]
        n = sum(int(pick.sum()) for pick in picks)
        if exact is None or n == 0:
            return
        chosen = np.concatenate([x[pick] for (x, *_), pick in zip(groups, picks, strict=True)])
        exact_costs = costs_of(exact(chosen), n, "the exact objective")
        start = 0
        for (_, costs, bounds, _), pick in zip(groups, picks, strict=True):
            k = int(pick.sum())
            costs[pick], bounds[pick] = exact_costs[start:start + k], 0.0
            start += k
        settled += n

    cost, bound = score(pop)
    evaluations = p
    history = [float(cost.min())]
    idx, others = np.arange(p), np.tile(np.arange(p - 1), (p, 1))
    paired = None  # the members of the last generation's close pairs, whose parents stand beside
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
        trial_cost, trial_bound = score(trial)
        evaluations += p
        if exact is not None:
            unsure = ~(np.abs(trial_cost - cost) > trial_bound + bound)  # NaN: unsure
            if unsure.any() and generation + 1 < config.generations:
                settle((trial, trial_cost, trial_bound, unsure), (pop, cost, bound, unsure))
            elif unsure.any():
                # The last generation: which of a pair survives matters only where one of the two
                # may be the best. The trial takes the member's place, the parent stands beside
                # the population, and the final settle below scores the two only where one may be
                # the best; DE's rule then picks the survivor of each pair.
                paired = np.flatnonzero(unsure)
        better = trial_cost <= cost
        if paired is not None:
            beside = pop[paired], cost[paired], bound[paired]
            better[paired] = True
        np.copyto(pop, trial, where=better[:, None])
        np.copyto(cost, trial_cost, where=better)
        np.copyto(bound, trial_bound, where=better)
        if paired is not None:
            pop, cost, bound = (np.concatenate([a, b]) for a, b in zip((pop, cost, bound), beside, strict=True))
        history.append(float(cost.min()))
    top = cost + bound
    if paired is not None:  # a pair's trial bounds its survivor only where the parent is not NaN
        top[paired[np.isnan(cost[p:])]] = np.inf  # (DE keeps a NaN parent, which the min skips)
    # those that may be the best (and approximate costs that came out NaN)
    contenders = np.isnan(cost) | (cost - bound <= (np.nanmin(top) if not np.isnan(top).all() else np.inf))
    if contenders.sum() > 1 or np.isnan(cost[contenders]).any():
        settle((pop, cost, bound, contenders))
    survivors = np.arange(p)  # where each member's survivor is, in the members' order (ties: the first)
    if paired is not None:  # the last generation's close pairs: DE's rule, on costs exact where it matters
        parents = np.arange(p, len(cost))
        kept = cost[paired] <= cost[parents]  # the trial's; NaN: the parent stays, as in DE
        survivors[paired[~kept]] = parents[~kept]
        history[-1] = float(cost[survivors].min())
    if np.isnan(cost[survivors]).all():
        raise ConfigError("the objective's cost is NaN for every candidate (a model that diverged?)")
    best = int(survivors[np.nanargmin(cost[survivors])])
    return DEResult(pop[best].copy(), float(cost[best]), evaluations, history, settled, float(bound[best]))
