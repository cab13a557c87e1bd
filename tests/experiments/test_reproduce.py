from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from dloshape.cli import main
from dloshape.experiments import presets, reproduce
from dloshape.experiments.presets import PAPER_TABLE1, Row


def test_table1_markdown_puts_ours_beside_the_papers() -> None:
    rows = (Row("timeseries", "pos", 5), Row("transformer", "pos-vel", 1))
    results = {"timeseries_pos_m5": {"rmse_cm": {"1": 0.31, "2": 0.6, "5": 1.5, "10": 3.0}, "latency_ms": 0.4,
                                     "params": 933672, "flops_per_sample": 8424000}}
    md = reproduce.table1_markdown(results, rows, "quick", 100)
    assert "| timeseries | Type 2 | 5 | 0.31 (0.27) | 0.60 (0.55) | 1.50 (1.72) | 3.00 (4.54)" in md
    assert "| transformer | Type 1 | 1 | — (0.71)" in md


def test_quick_preset_covers_every_baseline_row() -> None:
    rows = presets.TABLE1_PRESETS["quick"].rows
    assert {(r.model, r.state) for r in rows if r.model != "timeseries"} == {
        (k[0], k[1]) for k in PAPER_TABLE1 if k[0] != "timeseries"}
    assert len(presets.TABLE1_PRESETS["paper"].rows) == len(PAPER_TABLE1) == 20


@pytest.mark.slow
def test_reproduce_table2_end_to_end(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    tiny = presets.Table2Preset(episodes=3, nodes=(4,), epochs=1, training="quick", history=2)
    monkeypatch.setitem(reproduce.TABLE2_PRESETS, "quick", tiny)
    assert main(["reproduce", "table2", "--preset", "quick", "--out", str(tmp_path), "--quiet", "--workers", "1"]) == 0
    md = (tmp_path / "table2.md").read_text()
    assert "| RMSE [cm] |" in md and "(0.789)" in md and "—" not in md
    # Run again: the finished row is kept, nothing is retrained.
    before = (tmp_path / "results.jsonl").read_text()
    assert main(["reproduce", "table2", "--preset", "quick", "--out", str(tmp_path), "--quiet"]) == 0
    assert (tmp_path / "results.jsonl").read_text() == before
    capsys.readouterr()


def test_reproduce_rows_of_other_settings_are_kept_apart(tmp_path) -> None:  # type: ignore[no-untyped-def]
    # Issue 15: rows were keyed by name only, so a rerun with another preset or physics reused them.
    import dataclasses

    from dloshape.experiments.presets import TABLE1_PRESETS
    from dloshape.experiments.reproduce import _append, _results, _stamp

    quick, other = TABLE1_PRESETS["quick"], dataclasses.replace(TABLE1_PRESETS["quick"], episodes=7)
    path = tmp_path / "results.jsonl"
    _append(path, {"name": "a", "rmse_cm": {"1": 0.1}}, _stamp(quick))
    _append(path, {"name": "a", "rmse_cm": {"1": 9.9}}, _stamp(other))
    path.write_text(path.read_text() + '{"name": "b", "rmse_cm": {"1": 1.0}}\n')  # an older journal's row
    assert _stamp(quick) != _stamp(other)
    mine = _results(path, _stamp(quick))
    assert list(mine) == ["a"] and mine["a"]["rmse_cm"]["1"] == 0.1
    assert _results(path, _stamp(other))["a"]["rmse_cm"]["1"] == 9.9


def test_table1_markdown_has_the_baseline_rows_and_the_seeds_spread() -> None:
    rows = (Row("timeseries", "pos", 5, 0), Row("timeseries", "pos", 5, 1), Row("timeseries", "pos", 7))
    one = {"latency_ms": 0.4, "params": 933672, "flops_per_sample": 8424000}
    results = {"timeseries_pos_m5": {"rmse_cm": {"1": 0.30, "2": 0.6, "5": 1.5, "10": 3.0}, **one},
               "timeseries_pos_m5_s1": {"rmse_cm": {"1": 0.40, "2": 0.8, "5": 1.5, "10": 3.0}, **one},
               "persistence": {"rmse_cm": {"1": 0.65, "2": 1.2, "5": 2.24, "10": 3.58}, "latency_ms": 0.01,
                               "params": 0, "flops_per_sample": 0},
               "ridge_m5": {"rmse_cm": {"1": 0.42, "2": 0.95, "5": 1.63, "10": 2.24}, "latency_ms": 0.02,
                            "params": 30312, "flops_per_sample": 60480}}
    baselines = reproduce.baseline_rows((("persistence", None), ("ridge", 5), ("constant-velocity", None)))
    md = reproduce.table1_markdown(results, rows, "standard", 1000, baselines=baselines)
    # mean ± sample standard deviation of the two seeds: 0.35 ± 0.07 at h = 1
    assert "| timeseries | Type 2 | 5 (2 of 2 seeds) | 0.35 ± 0.07 (0.27) | 0.70 ± 0.14 (0.55) |" in md
    assert "| timeseries | Type 2 | 7 | — (0.23)" in md
    assert "| persistence | Type 2 | 1 | 0.65 | 1.20 | 2.24 | 3.58 |" in md
    assert "| ridge | Type 2 | 5 | 0.42 | 0.95 | 1.63 | 2.24 |" in md
    assert "| constant-velocity | Type 2 | 2 | — |" in md
    assert "1 of 1 models beat persistence" in md
    assert "h = 10: ridge_m5 (2.24 cm; 0 of 1 models below it)" in md


def test_the_standard_preset_is_data() -> None:
    p = presets.TABLE1_PRESETS["standard"]
    assert p.episodes == 1000 and p.patience is not None
    assert sorted(r.key[2] for r in p.rows) == [1, 1, 1, 3, 3, 3, 5, 5, 5, 7, 7, 7]
    assert {r.state for r in p.rows} == {"pos"} and sorted({r.seed for r in p.rows}) == [0, 1, 2]
    assert len({r.name for r in p.rows}) == 12
    assert [b for b, _ in p.baselines][:2] == ["persistence", "constant-velocity"]


@pytest.mark.slow
def test_reproduce_table1_standard_end_to_end_resumes_model_by_model(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                      capsys: pytest.CaptureFixture[str]) -> None:
    import json

    # The standard preset's shape (seeds, early stopping, baselines) at a tiny scale.
    tiny = dataclasses.replace(presets.TABLE1_PRESETS["standard"], episodes=3, epochs_timeseries=3,
                               rows=(Row("timeseries", "pos", 1, 0), Row("timeseries", "pos", 1, 1)),
                               baselines=(("persistence", None), ("ridge", 1)))
    monkeypatch.setitem(reproduce.TABLE1_PRESETS, "standard", tiny)
    args = ["reproduce", "table1", "--preset", "standard", "--out", str(tmp_path), "--quiet", "--workers", "1"]
    assert main(args) == 0
    md = (tmp_path / "table1.md").read_text()
    assert "| timeseries | Type 2 | 1 (2 of 2 seeds) |" in md and " ± " in md
    assert "| persistence | Type 2 | 1 |" in md and "| ridge | Type 2 | 1 |" in md and "Epochs run:" in md
    journal = tmp_path / "results.jsonl"
    rows = [json.loads(line) for line in journal.read_text().splitlines()]
    assert [r["name"] for r in rows] == ["timeseries_pos_m1", "timeseries_pos_m1_s1", "persistence", "ridge_m1"]
    assert all(r["epochs_run"] <= 3 for r in rows[:2])
    # Drop the second seed's row: a rerun trains that model again and nothing else.
    journal.write_text("\n".join(journal.read_text().splitlines()[:1] + journal.read_text().splitlines()[2:]) + "\n")
    (tmp_path / "runs" / "timeseries_pos_m1_s1.pt").unlink()
    first = (tmp_path / "runs" / "timeseries_pos_m1.pt").stat().st_mtime_ns
    assert main(args) == 0
    names = [json.loads(line)["name"] for line in journal.read_text().splitlines()]
    assert sorted(names) == sorted(["timeseries_pos_m1", "timeseries_pos_m1_s1", "persistence", "ridge_m1"])
    assert (tmp_path / "runs" / "timeseries_pos_m1.pt").stat().st_mtime_ns == first
    capsys.readouterr()
