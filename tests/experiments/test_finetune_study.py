"""``reproduce finetune`` end to end on a tiny preset: data, three models, evaluation, the table."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dloshape.experiments import finetune_study
from dloshape.experiments.finetune_study import FinetunePreset


def test_the_finetune_study_trains_three_models_and_reports_each(tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    from dloshape.models import load_checkpoint

    tiny = FinetunePreset(source_episodes=3, target_episodes=4, source_epochs=1, target_epochs=1, table4=None)
    monkeypatch.setitem(finetune_study.FINETUNE_PRESETS, "quick", tiny)
    md = finetune_study.reproduce_finetune("quick", tmp_path, workers=1, quiet=True)
    results = json.loads((tmp_path / "results.json").read_text())
    assert set(results) == {"source", "finetuned", "scratch"}
    for row in results.values():
        assert all(0 < row["rmse_cm"][h] < 1e3 for h in ("1", "2", "5", "10"))
    # The fine-tuned model started from the source model; the scratch model did not.
    assert load_checkpoint(tmp_path / "runs" / "finetuned.pt")["train_config"]["init"] == str(tmp_path / "runs" /
                                                                                          "source.pt")
    assert load_checkpoint(tmp_path / "runs" / "scratch.pt")["train_config"]["init"] is None
    text = md.read_text()
    assert "fine-tuned on 3 episodes of real_original" in text
    assert all(f"| {name}: " in text for name in ("source", "finetuned", "scratch"))
    # Resumable: a second run trains nothing (the checkpoints stay as they are) and writes the same table.
    stamps = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "runs").glob("*.pt")}
    assert finetune_study.reproduce_finetune("quick", tmp_path, workers=1, quiet=True).read_text() == text
    assert {p.name: p.stat().st_mtime_ns for p in (tmp_path / "runs").glob("*.pt")} == stamps
