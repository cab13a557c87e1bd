"""The hold diagnosis: what-ifs on a saved cell, and the model against the cell where a trial ended."""

from __future__ import annotations

import numpy as np
import pytest

from dloshape.sim import DualArmCableEnv


def test_a_restored_cell_goes_on_as_if_nothing_had_been_tried() -> None:
    env = DualArmCableEnv("original")
    env.reset()
    env.step(np.full(12, 0.1))
    saved = env.save_state()
    for _ in range(5):
        env.step(np.full(12, -0.3))
    env.restore_state(saved)
    after = env.step(np.zeros(12)).positions
    plain = DualArmCableEnv("original")
    plain.reset()
    plain.step(np.full(12, 0.1))
    np.testing.assert_array_equal(after, plain.step(np.zeros(12)).positions)


@pytest.mark.slow
def test_the_diagnosis_measures_the_settled_cell_and_the_model() -> None:
    from dloshape.experiments.hold_diagnosis import diagnose_target, diagnosis_markdown
    from dloshape.pretrained import default_checkpoint

    row = diagnose_target("move-stop+settle", "original", "rigid", 0, 0.2, str(default_checkpoint()))
    assert row["cell_drift_m"] < 0.002 and row["settle_s"] >= 1.5  # settled, the arms stopped: the cell barely moves
    assert row["settled_error_m"] > 0.02  # 0.2 s from the start: far from the target
    assert 0 < row["jacobian_error"] < np.inf and -1 <= row["cosine_min"] <= row["cosine_median"] <= 1
    assert row["joint_distance_rad"] > 0.05
    md = diagnosis_markdown([row])
    assert "| move-stop+settle | rigid | 0 |" in md and "move-stop+settle, medians over 1 targets" in md
