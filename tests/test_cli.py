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
    assert result["steps"] == 20 and result["cable"] == "original"
    # One figure three ways: simulated seconds per wall second, from control steps and physics steps.
    rtf = result["real_time_factor"]
    assert rtf == pytest.approx(result["steps_per_second"] * result["control_period_s"])
    assert rtf == pytest.approx(result["physics_steps_per_second"] * result["timestep_s"])
    assert 0 < rtf < 1e4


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
    assert result["episodes"] == 2 and result["workers"] == 1
    assert result["episodes_per_second"] == pytest.approx(2 / result["seconds"])
    assert result["projected_seconds_1000"] == pytest.approx(500 * result["seconds"])
    assert 0 < result["file_mb"] < 10 and 10 < result["peak_rss_parent_mb"] < 24 * 1024


def test_bench_model_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "model", "--json", "--repeats", "20"]) == 0
    result = json.loads(capsys.readouterr().out)
    for key in ("", "_batch32"):
        latency = result[f"latency_ms{key}"]
        assert result[f"speedup{key}"] == pytest.approx(latency["eager"] / latency["fast"])
    if "speedup_2threads" in result:  # native backend with two cores: the two-thread kernel is timed as well
        latency = result["latency_ms"]
        assert result["speedup_2threads"] == pytest.approx(min(latency["eager"], latency["eager_2threads"])
                                                           / latency["fast_2threads"])
    assert result["max_abs_diff"] < 1e-5  # the fast path computes the same function
    from dloshape.models.fast import kernel_paths

    # every kernel path this CPU runs, timed in the same run; the default's among them by its name
    assert set(result["paths"]) == {"eager", *kernel_paths()}
    assert result["path"] in result["paths"] or result["backend"] == "numba"
    for name, row in result["paths"].items():
        if name != "eager":
            assert row["speedup"] == pytest.approx(result["paths"]["eager"]["latency_ms"] / row["latency_ms"])
            assert row["max_abs_diff"] < (1e-5 if kernel_paths()[name][1] == "fp32" else 0.05)


def test_bundled_model_loads_and_matches_its_card() -> None:
    import numpy as np
    import torch

    from dloshape.models import load_model
    from dloshape.pretrained import default_checkpoint, demo_target

    model = load_model(default_checkpoint(), nodes=24, state="pos")
    assert model.spec.history == 5 and sum(p.numel() for p in model.parameters()) == 933672
    assert model.checkpoint is not None and model.checkpoint.fps == 20.0
    assert "optimizer" not in torch.load(default_checkpoint(), weights_only=True)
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


@pytest.mark.slow
def test_bench_mpc_names_its_path_and_times_every_kernel_path() -> None:
    from dloshape.bench import bench_mpc
    from dloshape.models.fast import kernel_paths

    result = bench_mpc(steps=1)
    assert set(result["paths"]) == {"eager", *kernel_paths()}
    assert result["paths"]["eager"]["mpc_step_ms"] == result["batched_eager_ms"]
    for name, row in result["paths"].items():
        assert row["speedup"] == pytest.approx(result["batched_eager_ms"] / row["mpc_step_ms"]), name
    # the default is one of the paths, by the name it runs under
    assert result["path"] in kernel_paths() or result["path"] in ("numba", "onednn", "eager")
