"""Differential evolution (DE/rand/1/bin) over a box, with a batched objective and warm starts.

The objective takes the whole population at once, ``(P, dim) -> (P,)``, so a generation is one
batched model call. Only trial vectors are evaluated; parents keep their known costs.
"""

from __future__ import annotations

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
    x: np.ndarray
    cost: float
    evaluations: int
    history: list[float]


def differential_evolution(objective: Callable[[np.ndarray], np.ndarray], lower: np.ndarray, upper: np.ndarray,
                           config: DEConfig, rng: np.random.Generator,
                           initial: np.ndarray | None = None) -> DEResult:
    """Minimise ``objective`` over the box [lower, upper].

    Args:
        objective: Batched: ``(P, dim)`` candidates -> ``(P,)`` costs.
        lower, upper: (dim,) bounds.
        config: DE settings.
        rng: Random generator (the only source of randomness).
        initial: Optional (K, dim) candidates placed in the first population (warm start); the
            rest is drawn uniformly in the box.
    """
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    dim, p = lower.shape[0], config.population
    pop = rng.uniform(lower, upper, size=(p, dim))
    if initial is not None:
        init = np.clip(np.atleast_2d(initial), lower, upper)[:p]
        pop[: len(init)] = init
    cost = np.asarray(objective(pop), dtype=float)
    evaluations = p
    history = [float(cost.min())]
    idx = np.arange(p)
    for _ in range(config.generations):
        # Three distinct partners per member, none equal to the member itself.
        r = np.stack([rng.permutation(p - 1)[:3] for _ in range(p)])
        r = r + (r >= idx[:, None])
        mutant = pop[r[:, 0]] + config.mutation * (pop[r[:, 1]] - pop[r[:, 2]])
        mutant = np.clip(mutant, lower, upper)
        cross = rng.random((p, dim)) < config.crossover
        cross[idx, rng.integers(0, dim, p)] = True  # at least one gene from the mutant
        trial = np.where(cross, mutant, pop)
        trial_cost = np.asarray(objective(trial), dtype=float)
        evaluations += p
        better = trial_cost <= cost
        pop[better], cost[better] = trial[better], trial_cost[better]
        history.append(float(cost.min()))
    best = int(np.argmin(cost))
    return DEResult(pop[best].copy(), float(cost[best]), evaluations, history)
