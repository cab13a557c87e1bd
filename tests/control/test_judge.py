"""The trial's rules, observation by observation (run_trial and the Gymnasium env share them)."""

from __future__ import annotations

import numpy as np

from dloshape.control.judge import TrialJudge, shape_errors
from dloshape.core import Observation, Status


def _obs(offset: float, status: Status | None = None) -> Observation:
    positions = np.zeros((4, 3))
    positions[:, 0] = offset
    return Observation(positions, np.zeros((4, 3)), np.zeros(12), np.zeros(12), np.zeros(12), 0.0,
                       status or Status(), 0.0)


def test_shape_errors_is_the_rmse_over_nodes_and_broadcasts() -> None:
    a, b = np.zeros((2, 4, 3)), np.zeros((4, 3))
    a[1, :, 2] = [1.0, 1.0, 0.0, 0.0]
    np.testing.assert_allclose(shape_errors(a, b), [0.0, np.sqrt(0.5)])


def test_success_needs_the_hold_and_a_dip_restarts_it() -> None:
    judge = TrialJudge(np.zeros((4, 3)), 0.1, hold_steps=2, max_steps=10, first=_obs(0.05))
    assert not judge.success
    for offset in (0.05, 0.2, 0.05, 0.05):
        judge.observe(_obs(offset))
        assert not judge.done
    judge.observe(_obs(0.05))
    assert judge.success and judge.done and judge.outcome is None and judge.steps == 5


def test_a_failure_status_ends_the_trial_even_within_tolerance() -> None:
    judge = TrialJudge(np.zeros((4, 3)), 0.1, hold_steps=0, max_steps=10, first=_obs(0.5))
    judge.observe(_obs(0.0, Status(overextended=True, joint_limit=True)))
    assert not judge.success and judge.done and judge.outcome == "overextended"


def test_timeout_and_divergence() -> None:
    judge = TrialJudge(np.zeros((4, 3)), 0.1, hold_steps=0, max_steps=2, first=_obs(0.5))
    judge.observe(_obs(0.5))
    assert not judge.done and judge.outcome is None
    judge.observe(_obs(0.5))
    assert judge.timed_out and judge.outcome == "timeout"
    judge = TrialJudge(np.zeros((4, 3)), 0.1, hold_steps=0, max_steps=2, first=_obs(0.5))
    judge.diverged()
    assert judge.done and judge.outcome == "diverged"
    # a start already within e is a success before any step (as run_trial's)
    assert TrialJudge(np.zeros((4, 3)), 0.1, 0, 2, _obs(0.01)).success
