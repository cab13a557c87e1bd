"""``dloshape bench`` on tiny problems: the fields each benchmark reports are there and sane."""

from __future__ import annotations

import math

import pytest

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
