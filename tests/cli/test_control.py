"""``dloshape control``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dloshape.cli import main


def test_control_through_the_stereo_cameras_at_the_models_rate(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("cv2", reason="the perception extra is not installed")
    from dloshape.models import ModelSpec, build_model
    from dloshape.models.checkpoint import save_checkpoint

    ckpt = tmp_path / "five.pt"
    save_checkpoint(ckpt, build_model(ModelSpec("timeseries", "pos", 2, 7, hidden=8, layers=1)).eval(), fps=5.0)
    assert main(["control", "--checkpoint", str(ckpt), "--cable", "real_original", "--target", "0",
                 "--perception", "stereo", "--time-limit", "0.4", "--threads", "1", "--json"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["steps"] == 2 and result["failure"] == "timeout"  # 0.4 s at 5 Hz, on perceived shapes
