"""The paper's cable presets and their table (``dloshape.sim.cable``)."""

from __future__ import annotations

import pytest

from dloshape import CABLES
from dloshape.sim import cable_table

# (diameter cm, length cm, weight kg, n) from the paper's Table III (sim) and Table IV (real).
PAPER = {
    "original": (4.35, 50, 0.03, 24), "heavier": (4.35, 50, 0.06, 24), "longer": (5.00, 60, 0.05, 24),
    "more_nodes": (4.35, 50, 0.03, 28), "shorter": (4.35, 25, 0.03, 24), "less_nodes": (5.00, 60, 0.05, 12),
    "real_original": (2.75, 98, 0.435, 7), "real_lighter": (1.00, 98, 0.298, 7),
    "real_longer": (1.00, 114, 0.205, 7), "real_less_nodes": (2.75, 69, 0.310, 5),
}


@pytest.mark.parametrize("name", sorted(PAPER))
def test_presets_match_the_paper(name: str) -> None:
    spec = CABLES[name]
    diameter, length, mass, n = PAPER[name]
    assert spec.diameter == pytest.approx(diameter / 100)
    assert spec.length == pytest.approx(length / 100)
    assert spec.mass == pytest.approx(mass)
    assert spec.n_nodes == n


def test_every_table_row_has_a_preset() -> None:
    assert set(PAPER) == set(CABLES)


def test_real_presets_state_physical_and_observed_discretisation() -> None:
    spec = CABLES["real_original"]
    assert spec.nodes == 7 and spec.segments > spec.nodes


def test_table_lists_every_preset() -> None:
    text = cable_table()
    for name in CABLES:
        assert name in text
