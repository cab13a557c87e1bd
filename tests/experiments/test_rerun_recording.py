"""Rerun recordings of a trial and of a dataset episode, read back with Rerun's own reader."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

rr = pytest.importorskip("rerun")

from dloshape.cli import main  # noqa: E402
from dloshape.data.store import load_episodes  # noqa: E402
from dloshape.experiments.targets import make_target  # noqa: E402
from dloshape.sim import CABLES  # noqa: E402


def _read(path: Path) -> dict[str, dict[str, list]]:
    """entity path -> column -> values over its rows (static rows under "static:" + path)."""
    out: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for chunk in rr.chunk.RrdReader(path).stream():
        batch = chunk.to_record_batch()
        key = ("static:" if chunk.is_static else "") + chunk.entity_path
        for name in batch.schema.names:
            if name in ("log_time", "rerun.controls.RowId"):  # the wall clock of logging, row ids
                continue
            out[key][name].extend(batch.column(name).to_pylist())
    return out


def test_a_dataset_episode_is_recorded_frame_by_frame(tiny_data: Path, tmp_path: Path) -> None:
    out = tmp_path / "ep.rrd"
    assert main(["view", str(tiny_data), "--episode", "2", "--rerun", str(out)]) == 0
    assert out.exists() and not (tmp_path / "ep.partial.rrd").exists()
    episode = load_episodes(tiny_data)[2]
    frames = len(episode["time"])
    got = _read(out)
    nodes = got["/world/cable/nodes"]
    assert sorted(nodes["step"]) == list(range(frames))
    order = np.argsort(nodes["step"])
    positions = np.array(nodes["Points3D:positions"])[order]
    np.testing.assert_array_equal(positions, episode["positions"])
    times = np.array([t.total_seconds() for t in nodes["time"]])[order]
    np.testing.assert_allclose(times, episode["time"], atol=1e-6)
    commands = got["/commands"]
    np.testing.assert_allclose(np.array(commands["Scalars:scalars"])[np.argsort(commands["step"])],
                               episode["commands"], atol=1e-6)
    grippers = np.array(got["/world/grippers"]["Points3D:positions"])
    assert grippers.shape == (frames, 2, 3)
    # the grippers hold the cable's ends: each within a few cm of its end node
    ends = episode["positions"][:, [0, -1]]
    assert np.linalg.norm(grippers[np.argsort(got["/world/grippers"]["step"])] - ends, axis=-1).max() < 0.1
    assert len(got["static:/commands"]["SeriesLines:names"][0]) == 12


def test_control_records_the_trial_with_its_target_error_and_outcome(tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "trial.rrd"
    assert main(["control", "--target", "0", "--time-limit", "0.2", "--rerun", str(out), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    got = _read(out)
    steps = result["steps"]
    assert steps == 4
    target = make_target(CABLES["original"], 0).positions
    np.testing.assert_allclose(np.array(got["static:/world/target/nodes"]["Points3D:positions"][0]), target,
                               atol=1e-6)
    errors = got["/error/rmse_m"]
    assert sorted(errors["step"]) == list(range(steps + 1))
    last = np.array(errors["Scalars:scalars"])[int(np.argmax(errors["step"]))]
    assert last[0] == pytest.approx(result["final_error_m"], rel=1e-6)
    assert sorted(got["/commands"]["step"]) == list(range(steps))  # U_k logged at the frame it follows
    events = [text for texts in got["/events"]["TextLog:text"] for text in texts]
    assert any(e.startswith("failed (timeout)") for e in events), events
    assert len(got["/world/grippers"]["step"]) == steps + 1


def test_a_refused_recording_leaves_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["control", "--target", "0", "--rerun", str(tmp_path / "trial.mp4")]) == 2
    assert "ends in .rrd" in capsys.readouterr().err
    assert main(["view", str(tmp_path / "none.h5"), "--rerun", str(tmp_path / "x.rrd")]) == 2
    assert list(tmp_path.iterdir()) == []
