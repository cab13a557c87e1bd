"""The rules that decide a shape-control trial: success, failure and timeout, observation by observation.

A trial succeeds when RMSE(X_d, X_k) < e for more than ``hold_steps`` consecutive observations; it
fails on the first observation whose status carries a failure (overextension, contact, a joint
limit, lost perception), on divergence, or when ``max_steps`` control steps pass without success.
``run_trial`` and the Gymnasium environment (``dloshape.envs``) both judge a trial with this one
object, so the two cannot disagree.
"""

from __future__ import annotations

import numpy as np

from dloshape.core import Observation

__all__ = ["TrialJudge", "node_speed", "shape_errors"]


def shape_errors(positions: np.ndarray, target: np.ndarray) -> np.ndarray:
    """RMSE(X_d, X): sqrt(mean over the N nodes of ||p_i - t_i||^2), ``positions`` and ``target``
    broadcasting to (..., N, 3) -> (...)."""
    return np.sqrt(((np.asarray(positions) - np.asarray(target)) ** 2).sum(-1).mean(-1))


def node_speed(velocities: np.ndarray) -> float:
    """How fast the cable moves: the RMS over its nodes of their speeds, m/s (``velocities (N, 3)``)."""
    return float(np.sqrt((np.asarray(velocities, dtype=float) ** 2).sum(-1).mean(-1)))


class TrialJudge:
    """Follows one trial and says when it has ended, and how.

    Args:
        target: (N, 3) target node positions, metres.
        tolerance: e, metres.
        hold_steps: Observations beyond the first that the RMSE must stay below e (0: one observation).
        max_steps: Control steps before the trial times out.
        first: The observation the trial starts from (a start already within e can succeed at once).
    """

    def __init__(self, target: np.ndarray, tolerance: float, hold_steps: int, max_steps: int, first: Observation):
        self.target = np.asarray(target, dtype=float)
        self.tolerance = float(tolerance)
        self.hold_steps = int(hold_steps)
        self.max_steps = int(max_steps)
        self.steps = 0
        self.failure: str | None = None
        self.error = float(shape_errors(first.positions, self.target))
        self._below = 1 if self.error < self.tolerance else 0  # consecutive observations below e

    @property
    def success(self) -> bool:
        """The RMSE has stayed below e for long enough (and no failure came first)."""
        return self.failure is None and self._below > self.hold_steps

    @property
    def timed_out(self) -> bool:
        """``max_steps`` control steps passed without success or failure."""
        return not self.success and self.failure is None and self.steps >= self.max_steps

    @property
    def done(self) -> bool:
        return self.success or self.failure is not None or self.steps >= self.max_steps

    @property
    def outcome(self) -> str | None:
        """``None`` on success or while the trial runs; else the failure, or ``timeout``."""
        if self.failure is not None:
            return self.failure
        return "timeout" if self.timed_out else None

    def observe(self, obs: Observation) -> float:
        """Take the observation after one more control step; returns its RMSE to the target."""
        self.steps += 1
        self.error = float(shape_errors(obs.positions, self.target))
        if obs.status.failure is not None:
            self.failure = obs.status.failure
        else:
            self._below = self._below + 1 if self.error < self.tolerance else 0
        return self.error

    def diverged(self) -> None:
        """The simulation diverged during the step (it produced no observation)."""
        self.failure = "diverged"
