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
    assert main(["cables", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["original"]["segments"] == 24


def test_bench_sim_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "sim", "--json", "--steps", "20"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["real_time_factor"] > 0 and result["steps_per_second"] > 0
    assert result["steps"] == 20


def test_bad_input_is_one_line_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--cable", "spaghetti", "--no-video", "--out", "/tmp/x"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("dloshape: error:") and "spaghetti" in err and "\n" not in err


@pytest.mark.render
def test_demo_writes_picture_and_video(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--out", str(tmp_path), "--duration", "1"]) == 0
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
    assert set(result["latency_ms"]) == {"eager", "fast"} and result["speedup"] > 0
    assert result["max_abs_diff"] < 1e-5
