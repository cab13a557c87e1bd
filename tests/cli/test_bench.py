"""``dloshape bench``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dloshape.cli import main


def test_bench_sim_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "sim", "--json", "--steps", "20"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["steps"] == 20 and result["cable"] == "original"
    # One figure three ways: simulated seconds per wall second, from control steps and physics steps.
    rtf = result["real_time_factor"]
    assert rtf == pytest.approx(result["steps_per_second"] * result["control_period_s"])
    assert rtf == pytest.approx(result["physics_steps_per_second"] * result["timestep_s"])
    assert 0 < rtf < 1e4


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
    assert result["path"] in result["paths"]
    for name, row in result["paths"].items():
        if name != "eager":
            assert row["speedup"] == pytest.approx(result["paths"]["eager"]["latency_ms"] / row["latency_ms"])
            assert row["max_abs_diff"] < (1e-5 if kernel_paths()[name][1] == "fp32" else 0.05)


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
    assert result["path"] in kernel_paths() or result["path"] in ("onednn", "eager")


@pytest.mark.parametrize(("args", "states", "warned"), [(["--states", "7"], 7, False), ([], 200, False),
                                                         (["--steps", "7"], 7, True)])
def test_bench_decisions_counts_states_and_steps_is_a_deprecated_alias(
        args: list[str], states: int, warned: bool, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    from dloshape import bench

    calls: list[int] = []

    def fake(states: int, checkpoint: str | None, seed: int) -> dict[str, object]:
        calls.append(states)
        return {"states": states}

    monkeypatch.setattr(bench, "bench_decisions", fake)
    assert main(["bench", "decisions", "--json", *args]) == 0
    captured = capsys.readouterr()
    assert calls == [states] and json.loads(captured.out)["states"] == states
    assert ("dloshape: warning: bench decisions --steps is deprecated" in captured.err) == warned, captured.err


@pytest.mark.parametrize(("args", "message"), [
    (["decisions", "--steps", "3", "--states", "4"], "bench decisions: give --states alone"),
    (["sim", "--states", "4"], "--states: only with bench decisions")])
def test_bench_states_is_refused_where_it_means_nothing(args: list[str], message: str,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"dloshape: error: {message}") and err.count("\n") == 1, err


def test_bench_train_json_trains_the_bundled_architecture(tiny_data: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from dloshape.models import load_model
    from dloshape.pretrained import default_checkpoint
    from dloshape.results import isa_class

    assert main(["bench", "train", "--json", "--data", str(tiny_data), "--epochs", "1"]) == 0
    result = json.loads(capsys.readouterr().out)
    bundled = load_model(default_checkpoint()).checkpoint
    assert bundled is not None
    assert (result["model"], result["state"], result["history"]) == ("timeseries", "pos", 5)
    assert (result["hidden"], result["layers"]) == (150, 2)  # the sim preset's sizes, as the model card says
    assert result["batch_size"] == bundled.train_config["batch_size"] and result["lr"] == bundled.train_config["lr"]
    assert result["epochs"] == 1 and result["precision"] == "fp32" and result["data"] == str(tiny_data)
    assert set(result["val_rmse_cm"]) == {"1", "5", "10"} and result["samples_per_second"] > 0
    assert result["isa_class"] == isa_class() == result["conditions"]["isa_class"]


@pytest.mark.parametrize(("args", "called"), [
    ([], {"epochs": 3, "data": None, "episodes": 40, "seed": 0, "workers": 2}),
    (["--epochs", "2", "--episodes", "5", "--workers", "1", "--seed", "3"],
     {"epochs": 2, "data": None, "episodes": 5, "seed": 3, "workers": 1}),
    (["--data", "d.h5"], {"epochs": 3, "data": "d.h5", "episodes": 40, "seed": 0, "workers": 2})])
def test_bench_train_defaults_and_its_page_per_instruction_set_class(
        args: list[str], called: dict[str, object], tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    from dloshape import bench
    from dloshape.results import isa_class

    calls: list[dict[str, object]] = []

    def fake(**kwargs: object) -> dict[str, object]:
        calls.append(kwargs)
        return {"epoch_s": 1.0}

    monkeypatch.setattr(bench, "bench_train", fake)
    monkeypatch.setattr("dloshape.results.load_average", lambda: 0.1)  # a quiet machine
    monkeypatch.chdir(tmp_path)
    assert main(["bench", "train", "--json", "--results", "out", *args]) == 0
    assert calls == [called]
    assert "\"epoch_s\": 1.0" in (tmp_path / "out" / f"bench-train-{isa_class()}.md").read_text()
    capsys.readouterr()
