"""``dloshape demo``."""

from __future__ import annotations

from pathlib import Path

import pytest

from dloshape.cli import main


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


@pytest.mark.slow
def test_demo_reaches_the_bundled_target(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--out", str(tmp_path), "--no-video"]) == 0
    out = capsys.readouterr().out
    assert "SUCCESS" in out and (tmp_path / "control.png").stat().st_size > 1000
