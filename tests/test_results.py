"""Published results carry their provenance and their pictures."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from dloshape.results import publish, stamp_line


def test_publish_stamps_the_file_and_copies_its_pictures(tmp_path: Path) -> None:
    made = tmp_path / "run"
    made.mkdir()
    (made / "table9.md").write_text("# Table 9\n\n| a |\n|---|\n| 1 |\n")
    (made / "curve.png").write_bytes(b"\x89PNG fake")
    out = publish(made / "table9.md", "table9-quick", tmp_path / "results", command="dloshape reproduce table9",
                  note="Two other jobs shared the cores.", pictures=[made / "curve.png"])
    assert out == tmp_path / "results" / "table9-quick.md"
    text = out.read_text().splitlines()
    assert text[0] == "# Table 9"
    text = text[2:]
    assert re.fullmatch(r"\*Generated \d{4}-\d\d-\d\d \d\d:\d\d UTC on .+ \((amx|avx512-bf16|avx512|avx2|\w+)\), "
                        r"\d+ cores, load average [\d.]+ by `dloshape reproduce table9` "
                        r"\(package commit \S+, physics version \d+\)\.\*", text[0])
    assert text[2] == "Two other jobs shared the cores."
    assert "![curve](table9-quick-curve.png)" in text
    assert (tmp_path / "results" / "table9-quick-curve.png").read_bytes() == b"\x89PNG fake"
    assert publish("# x", "y", None) is None


def test_stamp_names_the_command() -> None:
    assert "`dloshape bench sim`" in stamp_line("dloshape bench sim")


def test_a_bench_run_is_published_only_when_asked(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    from dloshape.cli import main

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("dloshape.results.load_average", lambda: 0.5)  # a quiet machine
    (tmp_path / "docs" / "results").mkdir(parents=True)
    main(["bench", "sim", "--steps", "2", "--json"])
    assert list((tmp_path / "docs" / "results").iterdir()) == []
    main(["bench", "sim", "--steps", "2", "--json", "--results", "docs/results"])
    published = (tmp_path / "docs" / "results" / "bench-sim.md").read_text()
    assert published.splitlines()[2].startswith("*Generated ") and "\"real_time_factor\"" in published
    capsys.readouterr()


def test_every_bench_records_the_cpu_and_the_load_before_and_after(monkeypatch: pytest.MonkeyPatch,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from dloshape.cli import main
    from dloshape.results import cpu_model

    loads = iter([0.25, 0.75])
    monkeypatch.setattr("dloshape.results.load_average", lambda: next(loads))
    assert main(["bench", "sim", "--steps", "2", "--json"]) == 0
    recorded = json.loads(capsys.readouterr().out)["conditions"]
    assert recorded["load_average_before"] == 0.25 and recorded["load_average_after"] == 0.75
    assert recorded["cpu"] == cpu_model() and recorded["busy"] is False


def test_a_busy_machine_publishes_only_when_told_and_the_stamp_says_so(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    import os

    from dloshape.cli import main

    monkeypatch.chdir(tmp_path)
    busy = 2.0 * (os.cpu_count() or 1) + 1
    monkeypatch.setattr("dloshape.results.load_average", lambda: busy)
    assert main(["bench", "sim", "--steps", "2", "--results", "out"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"the machine is busy (load average {busy:.2f}" in err[0] and "--allow-busy" in err[0]
    assert not (tmp_path / "out" / "bench-sim.md").exists()  # refused before the run
    assert main(["bench", "sim", "--steps", "2", "--results", "out", "--allow-busy"]) == 0
    stamp = (tmp_path / "out" / "bench-sim.md").read_text().splitlines()[2]
    assert f"Published from a busy machine (--allow-busy): load average {busy:.2f} before" in stamp
    loads = iter([0.1, busy])  # quiet before, busy by the end: the figures are shown, not published
    monkeypatch.setattr("dloshape.results.load_average", lambda: next(loads))
    (tmp_path / "out" / "bench-sim.md").unlink()
    assert main(["bench", "sim", "--steps", "2", "--results", "out"]) == 2
    captured = capsys.readouterr()
    assert "real_time_factor" in captured.out and "after the run; the figures above are not published" in captured.err
    assert not (tmp_path / "out" / "bench-sim.md").exists()
