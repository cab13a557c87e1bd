"""``dloshape collect --real CONFIG --dry-run``: the real-cell collection with the simulator standing in
for the robots and the cameras (safety layer, 5 Hz, stereo perception of the markers all real)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dloshape import CABLES, ConfigError
from dloshape.cells import standin
from dloshape.cells.collect_real import collect_real
from dloshape.cells.real import load_real_config
from dloshape.data.collect import CollectConfig
from dloshape.data.store import EPISODE_FIELDS, load_episodes, read_info

pytest.importorskip("cv2")
CABLE = CABLES["real_less_nodes"]


@pytest.fixture
def cell_file(tmp_path: Path) -> Path:
    path = tmp_path / "cell.json"  # the calibration is the simulated cameras' own in a dry run: never read
    path.write_text(json.dumps({"ur_host": "sim", "rb5_host": "sim", "calibration": "unused.json",
                                "control_period": 0.2, "safety": {"max_speed": 0.3}}))
    return path


def _config(episodes: int) -> CollectConfig:
    return CollectConfig(cable=CABLE, episodes=episodes, duration=1.0, fps=5.0, seed=3)


def test_a_dry_run_records_perceived_episodes_in_the_simulators_format(cell_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "real.h5"
    result = collect_real(_config(2), load_real_config(cell_file), out, dry_run=True, settle=0.4, progress=False)
    assert result.episodes == 2 and result.complete
    info = read_info(out)
    assert info.fps == 5.0 and info.nodes == CABLE.n_nodes and info.generator["source"].startswith("dry run")
    episodes = load_episodes(out, EPISODE_FIELDS)
    for e in episodes:
        assert e["positions"].shape == (5, CABLE.n_nodes, 3) and np.isfinite(e["positions"]).all()
        assert np.abs(e["commands"]).max() <= 0.3 + 1e-6  # the safety layer's bound, and the motion's epsilon
        # The arms moved (the motion ran), and the perceived cable moved with them.
        assert np.abs(np.diff(e["joint_positions"], axis=0)).max() > 1e-3
        assert np.linalg.norm(e["positions"][-1] - e["positions"][0], axis=-1).max() > 1e-3
        np.testing.assert_allclose(e["time"], np.arange(5) * 0.2, atol=1e-6)
    # Every episode starts from home.
    from dloshape.cells.collect_real import HOME_TOLERANCE
    from dloshape.sim.env import DualArmCableEnv

    home = DualArmCableEnv(CABLE).home_joints()
    for e in episodes:
        assert np.abs(e["joint_positions"][0] - home).max() < HOME_TOLERANCE + 1e-3


def test_an_interrupted_dry_run_stops_the_arms_keeps_finished_episodes_and_resumes(
        cell_file: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    made: list[standin.SimArms] = []
    real_dry_run_cell = standin.dry_run_cell
    steps = {"n": 0, "limit": 0}
    at_interrupt: dict[str, object] = {}

    def interrupting(*args, **kwargs):  # type: ignore[no-untyped-def]
        cell, arms, cameras = real_dry_run_cell(*args, **kwargs)
        made.append(arms)
        step = cell.step

        def step_then_interrupt(u):  # type: ignore[no-untyped-def]
            steps["n"] += 1
            obs = step(u)
            # Ctrl-C once the second episode is under way and the arms were just commanded to move.
            if steps["limit"] and steps["n"] >= steps["limit"] and np.abs(arms.pending).max() > 0 \
                    and not at_interrupt:
                at_interrupt.update(stops=list(arms.stops), pending=arms.pending.copy())
                raise KeyboardInterrupt
            return obs

        cell.step = step_then_interrupt  # type: ignore[method-assign]
        return cell, arms, cameras

    monkeypatch.setattr(standin, "dry_run_cell", interrupting)
    out = tmp_path / "real.h5"
    config, cell_config = _config(2), load_real_config(cell_file)
    collect_real(_config(1), cell_config, tmp_path / "one.h5", dry_run=True, settle=0.4, progress=False)
    per_episode = steps["n"]  # the steps of one episode: home, settle, record
    steps.update(n=0, limit=per_episode + per_episode // 2)  # Ctrl-C in the middle of the second episode
    with pytest.raises(KeyboardInterrupt):
        collect_real(config, cell_config, out, dry_run=True, settle=0.4, progress=False)
    arms = made[-1]
    # Interrupted while moving; both arms were stopped after it (not only by an earlier stop).
    assert np.abs(at_interrupt["pending"]).max() > 0  # type: ignore[call-overload]
    assert all(now > then for now, then in zip(arms.stops, at_interrupt["stops"], strict=True))  # type: ignore[call-overload]
    assert np.all(arms.pending == 0)
    parts = out.with_name(out.name + ".parts")
    assert not out.exists() and sorted(p.name for p in parts.glob("ep*.npz")) == ["ep000000.npz"]
    steps.update(n=0, limit=0)
    result = collect_real(config, cell_config, out, dry_run=True, settle=0.4, progress=False)
    assert (result.episodes, result.collected_now, result.resumed) == (2, 1, 1) and not parts.exists()


def test_a_dry_run_drops_an_episode_whose_markers_are_lost_and_counts_it(
        cell_file: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real_dry_run_cell = standin.dry_run_cell
    calls = {"n": 0}

    def blinding(*args, **kwargs):  # type: ignore[no-untyped-def]
        cell, arms, cameras = real_dry_run_cell(*args, **kwargs)
        nodes = cell.nodes

        def sometimes_blind():  # type: ignore[no-untyped-def]
            calls["n"] += 1
            return None if calls["n"] == 6 else nodes()  # one lost view, in the first recording

        cell.nodes = sometimes_blind
        return cell, arms, cameras

    monkeypatch.setattr(standin, "dry_run_cell", blinding)
    result = collect_real(_config(1), load_real_config(cell_file), tmp_path / "real.h5", dry_run=True, settle=0.4,
                          progress=False)
    assert result.episodes == 1 and result.dropped == {"perception_lost": 1}


def test_the_cell_rate_is_the_collection_rate(cell_file: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="collect at --fps 5"):
        collect_real(CollectConfig(cable=CABLE, episodes=1, duration=1.0, fps=20.0), load_real_config(cell_file),
                     tmp_path / "x.h5", dry_run=True)


def test_the_cli_dry_run_and_its_one_line_refusals(cell_file: Path, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    from dloshape.cli import main

    out = tmp_path / "cli.h5"
    assert main(["collect", "--real", str(cell_file), "--dry-run", "--cable", "real_less_nodes", "--episodes", "1",
                 "--duration", "1", "--out", str(out), "--quiet"]) == 0
    assert read_info(out).fps == 5.0  # the cell's rate, not the simulator collection's 20 fps
    for args, message in ((["--dry-run"], "give it --real CONFIG"),
                          (["--real", str(cell_file), "--dry-run", "--workers", "2"], "drop --workers"),
                          (["--real", str(cell_file), "--dry-run", "--fps", "20"], "collect at --fps 5")):
        capsys.readouterr()
        assert main(["collect", "--cable", "real_less_nodes", "--out", str(tmp_path / "y.h5"), *args]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1


def test_a_safety_stop_during_an_episode_drops_it_and_the_next_attempt_is_kept(
        cell_file: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from dloshape.robots.safety import SafetyStop

    real_dry_run_cell = standin.dry_run_cell
    calls = {"n": 0}

    def faulting(*args, **kwargs):  # type: ignore[no-untyped-def]
        cell, arms, cameras = real_dry_run_cell(*args, **kwargs)
        step = cell.step

        def step_or_fault(u):  # type: ignore[no-untyped-def]
            calls["n"] += 1
            if np.abs(u).max() > 0 and calls.get("faulted") is None:  # the first moving step of the recording
                calls["faulted"] = calls["n"]
                cell.stop()
                raise SafetyStop("left: driver error (simulated); arm stopped")
            return step(u)

        cell.step = step_or_fault
        return cell, arms, cameras

    monkeypatch.setattr(standin, "dry_run_cell", faulting)
    result = collect_real(_config(1), load_real_config(cell_file), tmp_path / "real.h5", dry_run=True, settle=0.4,
                          progress=False)
    assert result.episodes == 1 and result.dropped == {"safety_stop": 1}


def test_motion_faster_than_the_safety_layer_allows_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "slow.json"
    path.write_text(json.dumps({"ur_host": "sim", "rb5_host": "sim", "calibration": "unused.json",
                                "control_period": 0.2, "safety": {"max_speed": 0.1}}))
    with pytest.raises(ConfigError, match="below the motion's epsilon"):
        collect_real(_config(1), load_real_config(path), tmp_path / "x.h5", dry_run=True)
