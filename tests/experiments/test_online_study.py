from __future__ import annotations

import numpy as np

from dloshape.experiments.online_study import online_ablation, write_online_ablation
from dloshape.models import ModelSpec, build_model
from dloshape.models.checkpoint import save_checkpoint


def test_online_ablation_tests_before_it_trains(tmp_path) -> None:  # type: ignore[no-untyped-def]
    ckpt = tmp_path / "tiny.pt"
    save_checkpoint(ckpt, build_model(ModelSpec("timeseries", "pos", 2, 24, hidden=8, layers=1)).eval(), fps=20.0)
    result = online_ablation(ckpt, "shorter", lrs=(0.0, 1e-2), steps=12, episodes=1)
    none, fast = result.rmse_cm[0.0], result.rmse_cm[1e-2]
    assert none.shape == fast.shape == (1, 10)
    # The first prediction comes before any update, so it is the same with and without OL ...
    assert none[0, 0] == fast[0, 0]
    # ... and later ones differ only where OL changed the head.
    assert result.head_change[0.0] == 0.0 and result.head_change[1e-2] > 0
    assert not np.allclose(none[0, 1:], fast[0, 1:])
    md = write_online_ablation(result, tmp_path / "out").read_text()
    assert "| none |" in md and "| 0.01 |" in md
    assert (tmp_path / "out" / "online.png").stat().st_size > 0
