from __future__ import annotations

import json
from pathlib import Path

import pytest

from dloshape import CABLES
from dloshape.cli import main


def test_cables_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["cables"]) == 0
    out = capsys.readouterr().out
    for name in CABLES:
        assert name in out


def test_cables_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["cables", "--json", "--no-pluck"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["original"]["segments"] == 12 and data["original"]["nodes"] == 24
    assert "f1_hz" not in data["original"]


def test_bench_sim_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "sim", "--json", "--steps", "20"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["real_time_factor"] > 0 and result["steps_per_second"] > 0
    assert result["steps"] == 20


def test_bad_input_is_one_line_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--scripted", "--cable", "spaghetti", "--no-video", "--out", "/tmp/x"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("dloshape: error:") and "spaghetti" in err and "\n" not in err


@pytest.mark.render
def test_demo_writes_picture_and_video(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--scripted", "--out", str(tmp_path), "--duration", "1"]) == 0
    assert (tmp_path / "scripted_motion.png").stat().st_size > 1000
    assert (tmp_path / "scripted_motion.mp4").stat().st_size > 1000
    assert "failures: []" in capsys.readouterr().out


def test_bench_collect_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "collect", "--json", "--episodes", "2", "--workers", "1"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["episodes"] == 2 and result["projected_seconds_1000"] > 0 and result["peak_rss_parent_mb"] > 0


def test_bench_model_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "model", "--json", "--repeats", "20"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert {"eager", "fast"} <= set(result["latency_ms"]) and result["speedup"] > 0
    if result["backend"] == "native":  # two cores here: the two-thread kernel is timed as well
        assert {"eager_2threads", "fast_2threads"} <= set(result["latency_ms"]) and result["speedup_2threads"] > 0
    assert result["max_abs_diff"] < 1e-5


def test_bundled_model_loads_and_matches_its_card() -> None:
    import numpy as np

    from dloshape.models import load_model
    from dloshape.pretrained import default_checkpoint, demo_target

    model = load_model(default_checkpoint(), nodes=24, state="pos")
    assert model.spec.history == 5 and sum(p.numel() for p in model.parameters()) == 933672
    assert model.meta["fps"] == 20.0 and "optimizer" not in model.meta  # type: ignore[attr-defined]
    assert np.load(demo_target()).shape == (24, 3)


@pytest.mark.slow
def test_demo_reaches_the_bundled_target(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--out", str(tmp_path), "--no-video"]) == 0
    out = capsys.readouterr().out
    assert "SUCCESS" in out and (tmp_path / "control.png").stat().st_size > 1000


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
