"""Does the bfloat16 path keep the MPC's decisions? The study behind ``dloshape bench decisions``.

It calibrates :class:`~dloshape.control.mpc.ExactCheck`'s error bounds and compares the decisions
of the fp32, bfloat16 and checked-bfloat16 MPC on states of random-motion data; ``dloshape bench``
keeps the thin measuring wrapper (:func:`dloshape.bench.bench_decisions`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from dloshape.control.differential_evolution import ExactCosts, evolve
from dloshape.control.mpc import MPC, ExactCheck, MPCConfig
from dloshape.core import N_JOINTS, end_node_span
from dloshape.data.collect import CollectConfig, run_episode
from dloshape.errors import ConfigError
from dloshape.models import load_model
from dloshape.models.checkpoint import check_pairing, model_fps
from dloshape.models.fast import EagerPredictor, bf16_kernel, bf16_supported, make_fast
from dloshape.pretrained import default_checkpoint
from dloshape.sim.cable import CABLES

__all__ = ["approximation_errors", "decision_gaps", "decision_states", "decision_study", "decisions", "gap_summary"]

State = tuple[np.ndarray, np.ndarray, np.ndarray]  # (history (M, N, 3), past commands (M - 1, 12), target (N, 3))


def decision_study(n_states: int = 200, checkpoint: str | None = None, episodes: int = 10,
                   seed: int = 0) -> dict[str, Any]:
    """``bench decisions``' figures (see :func:`dloshape.bench.bench_decisions`, which runs it on
    a set number of torch threads)."""
    model = load_model(checkpoint or default_checkpoint())
    _check_model(model, str(checkpoint or default_checkpoint()))
    if not bf16_supported():
        raise ConfigError("bench decisions compares the bfloat16 path with fp32; this CPU has no native bfloat16")
    states = decision_states(model, n_states, episodes, seed)
    eager = EagerPredictor(model)
    reference = decisions(model, eager, states)
    reseeded = decisions(model, eager, states, seed_offset=100_000)
    bf16_predictor, fp32_predictor = make_fast(model, threads=1, precision="bf16"), make_fast(model, threads=1)
    bf16 = decisions(model, bf16_predictor, states)
    checked = decisions(model, bf16_predictor, states, check=ExactCheck(fp32_predictor))
    # The yardstick: fp32 with another seed, i.e. how much DE's own randomness moves the choice.
    g, r, c = (decision_gaps(reference, other) for other in (bf16, reseeded, checked))

    def same_first(other: dict[str, np.ndarray]) -> float:
        return float(np.mean([np.allclose(a[:N_JOINTS], b[:N_JOINTS])
                              for a, b in zip(reference["decisions"], other["decisions"], strict=True)]))

    calibration = decision_states(model, max(n_states // 2, 1), episodes, seed + 1)
    single, pairs, spans = approximation_errors(model, bf16_predictor, fp32_predictor, calibration)

    def quantiles(x: np.ndarray) -> dict[str, float]:
        return {**{f"p{q}": float(np.percentile(x, q)) for q in (50, 90, 99)}, "max": float(x.max())}

    return {"states": len(states), "episodes": episodes, "seed": seed, "cost_gap_bf16": gap_summary(g),
            "cost_gap_fp32_other_seed": gap_summary(r), "share_same_first_command": same_first(bf16),
            "cost_gap_bf16_checked": gap_summary(c), "share_same_first_command_bf16_checked": same_first(checked),
            "exact_evaluations_per_step_bf16_checked": float(np.mean(checked["exact_evaluations"])),
            "cost_error_bf16": {**quantiles(single), "candidates": int(single.size), "states": len(calibration),
                                "seed": seed + 1},
            "comparison_error_bf16": {**quantiles(pairs), "comparisons": int(pairs.size),
                                      "states": len(calibration), "seed": seed + 1},
            "span_error_bf16": {**quantiles(spans), "candidates": int(spans.size), "unit": "d_L"},
            "bf16_kernel": bf16_kernel(),
            "checkpoint": str(checkpoint or "bundled")}


def _check_model(model: Any, label: str) -> None:
    """Refuse a model that does not fit the study's data: the original cable's positions (the data
    is collected at the model's own rate, so any rate fits)."""
    check_pairing(label, model.spec, model_fps(model), against="bench decisions' data (the original cable)",
                  nodes=CABLES["original"].n_nodes, state="pos",
                  nodes_hint="bench decisions runs on the original cable's positions")


def decision_states(model: Any, n_states: int = 200, episodes: int = 10,
                    seed: int = 0) -> list[State]:
    """``bench decisions``' states: ``n_states`` windows (the model's history of states, the past
    commands, the target: the shape 2 s later) spread over ``episodes`` random-motion episodes of
    the original cable, collected in memory with ``seed``."""
    m = model.spec.history
    cable = CABLES["original"]
    fps = model.checkpoint.fps if model.checkpoint is not None else CollectConfig.fps
    _check_model(model, model.checkpoint.path if model.checkpoint is not None else "the model")
    config = CollectConfig(cable=cable, episodes=episodes, seed=seed, fps=fps)
    lead = round(2.0 * config.fps)
    windows: list[State] = []
    per_episode = -(-n_states // episodes)
    for e in range(episodes):
        arrays = run_episode(config, e).arrays
        if arrays is None:
            continue
        x, u = arrays["positions"], arrays["commands"]
        starts = np.linspace(m - 1, len(x) - 1 - lead, per_episode).astype(int)
        windows += [(x[t - m + 1: t + 1], u[t - m + 1: t], x[t + lead]) for t in starts]
    return windows[:n_states]


def decisions(model: Any, predictor: Any, states: list[State], seed_offset: int = 0,
              check: ExactCheck | None = None) -> dict[str, np.ndarray]:
    """For each state, a fresh default MPC (DE seed: the state's index + ``seed_offset``; ``check``
    its :class:`~dloshape.control.mpc.ExactCheck`) solves once with ``predictor``; returns its
    decision vectors, their costs scored by ``model`` in fp32 and the candidates scored again."""
    m = model.spec.history
    cable = CABLES["original"]
    threshold = MPCConfig().stretch_ratio * end_node_span(cable)
    scorer = EagerPredictor(model)
    chosen, costs, exact = [], [], []
    for k, (x, past, target) in enumerate(states):
        mpc = MPC(predictor, m, target, threshold, MPCConfig(seed=k + seed_offset), check=check)
        mpc.step(x, past)
        exact.append(mpc.last_exact_evaluations)
        s = torch.as_tensor(np.asarray(x, dtype=np.float32))[None]
        pc = torch.as_tensor(np.asarray(past, dtype=np.float32))[None]
        chosen.append(mpc.last_decision)
        costs.append(float(mpc.evaluate(s, pc, mpc.last_decision[None], scorer)[0]))
    return {"decisions": np.stack(chosen), "costs": np.asarray(costs), "exact_evaluations": np.asarray(exact)}


def approximation_errors(model: Any, approx: Any, exact: Any,
                         states: list[State]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each state, DE solves the default MPC's first step with ``exact``; every candidate it
    scores is scored by ``approx`` too. Returns, in metres, |approx's cost - exact's| of every
    candidate and |approx's cost difference - exact's| of every pair DE compares (a trial and its
    parent): what :class:`~dloshape.control.mpc.ExactCheck`'s ``cost_error`` must cover against an
    exact cost and, summed for the two, against another approximate one; and, as a fraction of d_L,
    each candidate's largest error of a predicted end-to-end span (what ``span_error`` must cover)."""
    m = model.spec.history
    config = MPCConfig()
    threshold = config.stretch_ratio * end_node_span(CABLES["original"])
    probes = []
    for k, (x, past, target) in enumerate(states):
        mpc = MPC(exact, m, target, threshold, config)
        s = torch.as_tensor(np.asarray(x, dtype=np.float32))[None]
        u = torch.as_tensor(np.asarray(past, dtype=np.float32))[None]
        probe = _ApproximationProbe(mpc, s, u, exact, approx)
        bound = np.full(mpc.dim, config.command_bound)
        evolve(probe, -bound, bound, config.de, np.random.default_rng(k), np.zeros((1, mpc.dim)))
        probes.append(probe)
    return (np.concatenate([e for p in probes for e in p.cost_errors]),
            np.concatenate([e for p in probes for e in p.pair_errors]),
            np.concatenate([e for p in probes for e in p.span_errors]))


class _ApproximationProbe(ExactCosts):
    """DE's costs by the exact predictor, each candidate scored by the approximate one beside it;
    records the approximation's errors. DE's own survivor rule (``ExactCosts.survivors``) says which
    approximate costs the population keeps."""

    def __init__(self, mpc: MPC, states: torch.Tensor, past: torch.Tensor, exact: Any, approx: Any):
        super().__init__(lambda x: mpc.evaluate(states, past, x, exact))
        self.mpc, self.states, self.past, self.exact, self.approx = mpc, states, past, exact, approx
        self.cost_errors: list[np.ndarray] = []
        self.pair_errors: list[np.ndarray] = []
        self.span_errors: list[np.ndarray] = []
        self._approximate: np.ndarray | None = None  # the latest scored candidates' approximate costs
        self._parents: np.ndarray | None = None  # the population's approximate costs

    def score(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        (costs, span), (approximate, approximate_span) = (
            self.mpc.costs_and_spans(self.states, self.past, x, predictor) for predictor in (self.exact, self.approx))
        self.cost_errors.append(np.abs(approximate - costs))
        self.span_errors.append(np.abs(approximate_span - span).max(-1) / self.mpc.stretch_threshold)
        if self._parents is None:  # the initial population
            self._parents = approximate.copy()
        self._approximate = approximate
        return costs, np.zeros(len(x))

    def survivors(self, trial: np.ndarray, trial_cost: np.ndarray, trial_bound: np.ndarray, pop: np.ndarray,
                  cost: np.ndarray, bound: np.ndarray) -> np.ndarray:
        assert self._parents is not None and self._approximate is not None
        self.pair_errors.append(np.abs((self._approximate - self._parents) - (trial_cost - cost)))
        better = super().survivors(trial, trial_cost, trial_bound, pop, cost, bound)
        self._parents[better] = self._approximate[better]
        return better


def decision_gaps(reference: dict[str, np.ndarray], other: dict[str, np.ndarray]) -> np.ndarray:
    """The relative gap of ``other``'s fp32-scored costs over ``reference``'s, per state."""
    return (other["costs"] - reference["costs"]) / np.abs(reference["costs"])


def gap_summary(x: np.ndarray) -> dict[str, float]:
    """Median, 95th percentile, max, min and the share within 1 % (a gap of at most 0.01)."""
    return {"median": float(np.median(x)), "p95": float(np.percentile(x, 95)), "max": float(x.max()),
            "min": float(x.min()), "share_within_1pct": float(np.mean(x <= 0.01))}


