"""``dloshape bench`` on tiny problems: the fields each benchmark reports are there and sane."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from dloshape import ConfigError, DataError
from dloshape.control.differential_evolution import DEConfig
from dloshape.control.mpc import MPCConfig
from dloshape.models import ModelSpec

PATHS = ("amx", "avx512-bf16", "avx512", "avx2", "generic", "onednn", "eager")


def test_bench_mpc_reports_its_step_time_horizon_solver_period_and_path() -> None:
    from dloshape.bench import bench_mpc

    tiny = MPCConfig(horizon=2, de=DEConfig(population=4, generations=1))
    result = bench_mpc(steps=1, threads=1, mpc=tiny, spec=ModelSpec("timeseries", "pos", 2, 24, hidden=8, layers=1))
    for key in ("mpc_step_ms", "mpc_step_ms_fp32", "batched_eager_ms", "per_candidate_ms"):
        assert math.isfinite(result[key]) and result[key] > 0, key
    assert result["horizon"] == 2 and result["population"] == 4 and result["generations"] == 1
    assert result["solver"] == "DE/rand/1/bin, P 4, G 1, warm-started"
    assert result["control_period_ms"] == pytest.approx(50.0)  # the simulated cell's 20 Hz
    assert result["fits_control_period"] == (result["mpc_step_ms"] <= result["control_period_ms"])
    assert result["path"] in PATHS and set(result["paths"]) <= {*PATHS}
    assert result["paths"]["eager"] == {"mpc_step_ms": result["batched_eager_ms"], "speedup": 1.0}
    assert result["speedup"] == pytest.approx(result["batched_eager_ms"] / result["mpc_step_ms"])
    assert result["exact_evaluations_per_step"] >= 0 and result["steps"] == 1
    # the fast path and the baselines make the same decisions (the same seed, the same model)
    assert result["max_command_diff"] < 1e-4
    # and what `dloshape control` runs without --method, timed on its own closed loop
    from dloshape.control.loop import DEFAULT_METHOD

    default = result["default"]
    assert default["method"] == DEFAULT_METHOD and default["control_period_ms"] == pytest.approx(50.0)
    assert math.isfinite(default["step_ms"]) and default["step_ms"] > 0
    assert default["fits_control_period"] == (default["step_ms"] <= default["control_period_ms"])
    if DEFAULT_METHOD == "ends":
        assert default["horizon"] is None and default["solver"].startswith("none")


def test_the_decision_studys_parts_still_import_from_bench() -> None:
    from dloshape import bench
    from dloshape.experiments import decisions

    assert bench.decision_states is decisions.decision_states and bench.gap_summary is decisions.gap_summary
    with pytest.raises(AttributeError, match="no attribute"):
        bench.no_such_name  # noqa: B018


TINY_SPEC = ModelSpec("timeseries", "pos", 2, 24, hidden=8, layers=1)


def test_bench_train_times_epochs_and_scores_the_validation_split(tiny_data: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    from dloshape import evaluate as evaluation
    from dloshape.bench import _bundled_training, bench_train

    scored: list[tuple[list[int], dict[int, float]]] = []
    evaluate = evaluation.evaluate

    def recorded(data: Path, checkpoint: Path, horizons: list[int], **kwargs: object) -> evaluation.EvalResult:
        result = evaluate(data, checkpoint, horizons, **kwargs)  # type: ignore[arg-type]
        scored.append((horizons, result.rmse_cm))
        return result

    monkeypatch.setattr(evaluation, "evaluate", recorded)
    result = bench_train(epochs=2, data=tiny_data, threads=1, spec=TINY_SPEC)
    # the figures are `dloshape evaluate`'s, on the checkpoint's own split
    assert scored == [([1, 5, 10], {int(h): v for h, v in result["val_rmse_cm"].items()})]
    _, _, schedule, _ = _bundled_training()  # the bundled model's schedule, whatever the architecture
    assert result["batch_size"] == schedule.batch_size and result["lr"] == schedule.lr
    assert result["precision"] == "fp32" and result["device"] == "cpu" and result["threads"] == 1
    assert (result["history"], result["hidden"], result["layers"], result["nodes"]) == (2, 8, 1, 24)
    assert result["epochs"] == 2 and len(result["epochs_s"]) == 2
    assert result["epoch_s"] == pytest.approx(float(np.median(result["epochs_s"])))
    assert result["samples_per_second"] == pytest.approx(result["train_windows"] / result["epoch_s"])
    assert result["episodes"] == 8 and result["train_episodes"] < 8 and result["val_windows"] > 0
    assert result["data"] == str(tiny_data) and result["collect"] is None and result["collect_s"] is None
    assert set(result["val_rmse_cm"]) == {"1", "5", "10"} and all(v > 0 for v in result["val_rmse_cm"].values())
    assert result["isa_class"] and math.isfinite(result["val_rmse_cm_h1_training"])
    assert math.isfinite(result["validation_s"]) and result["validation_s"] >= 0


def test_bench_train_collects_its_own_episodes_outside_the_timing() -> None:
    from dloshape.bench import bench_train

    result = bench_train(epochs=1, episodes=3, workers=1, threads=1, duration=1.0, spec=TINY_SPEC)
    assert result["data"] == "collected" and result["episodes"] == 3 and result["frames_per_episode"] == 20
    collected = result["collect"]
    assert collected["cable"] == "original" and collected["episodes"] == 3 and collected["duration_s"] == 1.0
    assert result["collect_s"] == collected["seconds"] > 0
    assert len(result["epochs_s"]) == 1 and result["epoch_s"] == result["epochs_s"][0]
    assert set(result["val_rmse_cm"]) == {"1", "5", "10"}


@pytest.mark.parametrize(("kwargs", "error", "message"), [
    ({"epochs": 0}, ConfigError, "epochs must be an integer >= 1, got 0"),
    ({"episodes": 0}, ConfigError, "episodes must be an integer >= 1, got 0"),
    ({"data": "nothing.h5"}, DataError, "nothing.h5: no such file")])
def test_bench_train_refuses_bad_input_before_any_work(kwargs: dict[str, object], error: type[Exception],
                                                       message: str, tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    from dloshape.bench import bench_train

    monkeypatch.chdir(tmp_path)
    with pytest.raises(error, match=message):
        bench_train(**kwargs)  # type: ignore[arg-type]
