from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from dloshape import CABLES, ConfigError, DualArmCableEnv
from dloshape.cli import main
from dloshape.control.loop import METHODS, Method, TrialConfig, run_trial
from dloshape.errors import DloShapeError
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
    # A tolerance no 0.2 s motion can meet: the trial must run all 4 steps and time out.
    config = TrialConfig(method="mpc+ol", time_limit=0.2, tolerance=1e-4)
    applied = [np.zeros(12)]
    result = run_trial(env, load_model(model_path), target, config, start=start,
                       on_step=lambda _k, obs, _e: applied.append(obs.command))
    assert not result.success and result.failure == "timeout"
    changes = np.diff(applied, axis=0)  # (4, 12), from rest
    assert result.max_command_step == pytest.approx(np.abs(changes).max()) and result.max_command_step > 0
    assert result.rms_command_step == pytest.approx(np.sqrt((changes ** 2).mean()))
    assert result.steps == 4 and result.time_s == pytest.approx(4 * env.control_period)
    assert len(result.errors) == len(result.shapes) == 5 and result.mpc_step_ms_mean > 0
    rmse = lambda x: float(np.sqrt(((x - target) ** 2).sum(-1).mean()))  # noqa: E731
    assert result.errors[0] == pytest.approx(rmse(start.positions))
    assert [rmse(x) for x in result.shapes] == pytest.approx(result.errors)
    assert result.final_error_m == result.errors[-1]
    last = env.last_observation
    assert last is not None and np.array_equal(result.shapes[-1], last.positions)
    np.testing.assert_allclose(env.data.ctrl, 0.0)  # the arms were stopped when the trial ended
    assert result.to_dict() == {k: getattr(result, k) for k in result.to_dict()}


def test_a_checked_bf16_trial_learns_online_and_runs_to_its_limit(model_path: Path) -> None:
    from dloshape.models.fast import bf16_supported

    if not bf16_supported():
        pytest.skip("this CPU has no native bfloat16")
    env = DualArmCableEnv("original")
    start = start_trial(env, 1)
    target = make_target(CABLES["original"], 0).positions
    config = TrialConfig(method="mpc+ol", time_limit=0.2, tolerance=1e-4, precision="bf16-checked")
    result = run_trial(env, load_model(model_path), target, config, start=start)
    assert result.steps == 4 and result.failure == "timeout" and np.isfinite(result.errors).all()
    with pytest.raises(ConfigError, match="precision must be one of"):
        TrialConfig(precision="bf16-exact")


def test_max_command_step_bounds_every_change_of_the_applied_command(model_path: Path) -> None:
    env = DualArmCableEnv("original")
    start = start_trial(env, 1)
    target = make_target(CABLES["original"], 0).positions
    config = TrialConfig(time_limit=0.2, tolerance=1e-4, max_command_step=0.02)
    result = run_trial(env, load_model(model_path), target, config, start=start)
    assert result.steps == 4 and 0 < result.max_command_step <= 0.02 + 1e-12
    with pytest.raises(ConfigError, match="max_command_step"):
        TrialConfig(max_command_step=0.0)


def test_methods_parse_and_print_as_in_the_paper() -> None:
    for name in METHODS:
        method = Method.parse(name)
        assert str(method) == name and Method.parse(method) is method
        assert method.online == ("+ol" in name) and method.interpolate == name.endswith("+i")
    assert TrialConfig(method="mpc+ol").method == Method(online=True)
    for bad in ("MPC", "mpc+i+ol", "mpc+ol+ol", "mpc+x", "ol", ""):
        with pytest.raises(ConfigError, match="method must be one of"):
            Method.parse(bad)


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


def test_the_harness_runs_the_cell_at_the_models_rate_and_keeps_what_was_asked(tmp_path: Path) -> None:
    import torch

    from dloshape.cells import RealCellConfig
    from dloshape.experiments.harness import TrialOutputs, run_shape_trial
    from dloshape.models import build_model
    from dloshape.models.checkpoint import save_checkpoint

    torch.manual_seed(0)
    ckpt = tmp_path / "five.pt"
    save_checkpoint(ckpt, build_model(ModelSpec("timeseries", "pos", 2, 24, hidden=8, layers=1)).eval(), fps=5.0)
    model = load_model(ckpt)
    target = make_target(CABLES["original"], 0).positions
    lines: list[str] = []
    from dloshape.control.mpc import MPCConfig

    # Slow commands (an untrained model's choice must not end the trial early) and an unreachable tolerance.
    config = TrialConfig(time_limit=1.0, tolerance=1e-4, mpc=MPCConfig(command_bound=0.02))
    run = run_shape_trial(model, CABLES["original"], target, config, start=2,
                          outputs=TrialOutputs(plot=tmp_path / "p.png", progress_every=0.4), log=lines.append)
    assert run.control_period == pytest.approx(0.2) and run.result.steps == 5  # 1 s at the model's 5 fps
    assert len(lines) == 1 + 5 // 2 and "(start)" in lines[0]  # the start, then every 2 steps (0.4 s)
    assert run.plot is not None and run.plot.stat().st_size > 1000 and run.summary()["plot"] == str(run.plot)
    env = DualArmCableEnv("original")
    assert np.allclose(run.result.shapes[0], start_trial(env, 2).positions, atol=1e-9)  # start configuration 2
    real = RealCellConfig(ur_host="u", rb5_host="r", calibration="c.json", control_period=0.2)
    with pytest.raises(ConfigError, match="real cell has no renderer"):
        run_shape_trial(model, CABLES["original"], target, TrialConfig(), real=real,
                        outputs=TrialOutputs(video=tmp_path / "v.mp4"))
    with pytest.raises(DloShapeError, match="trained at 5 fps, the real cell runs at 20 fps"):
        run_shape_trial(model, CABLES["original"], target, TrialConfig(),
                        real=dataclasses.replace(real, control_period=0.05))
