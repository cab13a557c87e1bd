"""``dloshape cables``."""

from __future__ import annotations

import json

import pytest

from dloshape import CABLES
from dloshape.cli import main


def test_cables_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["cables"]) == 0
    out = capsys.readouterr().out
    for name in CABLES:
        assert name in out


def test_cables_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["cables", "--json", "--no-pluck"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["original"]["segments"] == 12 and data["original"]["nodes"] == 24
    assert "f1_hz" not in data["original"]
