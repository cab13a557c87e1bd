from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from dloshape import CABLES, ConfigError, DualArmCableEnv
from dloshape.cli import main
from dloshape.control.loop import TrialConfig, run_trial
from dloshape.experiments.targets import make_target, start_trial
from dloshape.models import ModelSpec, load_model
from dloshape.train import PRESETS, train


@pytest.fixture(scope="module")
def model_path(tiny_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ctl") / "ts.pt"
    cfg = dataclasses.replace(PRESETS["quick"], epochs=2, batch_size=64, device="cpu")
    train(tiny_data, ModelSpec("timeseries", "pos", 2, hidden=32, layers=1), cfg, out, progress=False)
    return out


def test_targets_are_reproducible_and_feasible() -> None:
    a = make_target(CABLES["original"], 3)
    b = make_target(CABLES["original"], 3)
    c = make_target(CABLES["original"], 4)
    assert np.array_equal(a.positions, b.positions) and not np.allclose(a.positions, c.positions)
    assert a.positions.shape == (24, 3) and a.positions[:, 2].min() > 0


def test_a_reached_target_is_a_success(model_path: Path) -> None:
    env = DualArmCableEnv("original")
    start = start_trial(env, 0)
    result = run_trial(env, load_model(model_path), start.positions + 0.001, TrialConfig(time_limit=1.0), start=start)
    assert result.success and result.steps == 0 and result.failure is None


def test_trial_reports_timeout_and_its_figures(model_path: Path) -> None:
    env = DualArmCableEnv("original")
    start = start_trial(env, 1)
    target = make_target(CABLES["original"], 0).positions
    result = run_trial(env, load_model(model_path), target, TrialConfig(method="mpc+ol", time_limit=0.2), start=start)
    assert result.steps == 4 and len(result.errors) == 5 and result.mpc_step_ms_mean > 0
    if not result.success:
        assert result.failure == "timeout"
    assert set(result.to_dict()) >= {"success", "failure", "final_error_m", "time_s", "steps", "mpc_step_ms_mean"}


def test_other_node_counts_need_interpolation(model_path: Path) -> None:
    env = DualArmCableEnv("less_nodes")
    start = start_trial(env, 0)
    target = make_target(CABLES["less_nodes"], 0).positions
    with pytest.raises(ConfigError, match="mpc\\+i"):
        run_trial(env, load_model(model_path), target, TrialConfig(method="mpc"), start=start)
    result = run_trial(env, load_model(model_path), target, TrialConfig(method="mpc+ol+i", time_limit=0.1),
                       start=start)
    assert result.steps == 2
    with pytest.raises(ConfigError, match=r"\(12, 3\)"):
        run_trial(env, load_model(model_path), np.zeros((24, 3)), TrialConfig(method="mpc+i"), start=start)


def test_cli_control_json_plot_and_target_file(model_path: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "t.npy"
    np.save(target, make_target(CABLES["original"], 2).positions)
    assert main(["control", "--checkpoint", str(model_path), "--target", str(target), "--time-limit", "0.1",
                 "--json", "--plot", str(tmp_path / "p.png")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"success", "failure", "final_error_m", "time_s", "steps", "mpc_step_ms_mean"} <= set(out)
    assert (tmp_path / "p.png").stat().st_size > 1000
    np.save(target, np.zeros((5, 3)))
    assert main(["control", "--checkpoint", str(model_path), "--target", str(target)]) == 2
    assert "(24, 3)" in capsys.readouterr().err


def test_longer_target_motions_move_targets_further() -> None:
    env = DualArmCableEnv("original")
    start = start_trial(env, 0).positions

    def distance(target: np.ndarray) -> float:
        return float(np.sqrt(((target - start) ** 2).sum(-1).mean()))

    easy = [distance(make_target(CABLES["original"], k).positions) for k in range(3)]
    hard = [distance(make_target(CABLES["original"], k, motion_seconds=(8.0, 14.0)).positions) for k in range(3)]
    assert np.median(hard) > np.median(easy)
    with pytest.raises(ConfigError, match="motion_seconds"):
        make_target(CABLES["original"], 0, motion_seconds=(3.0, 1.0))
