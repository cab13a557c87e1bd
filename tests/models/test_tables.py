from __future__ import annotations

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
