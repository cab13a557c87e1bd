"""Cable presets and the cables derived from them."""

from __future__ import annotations

import pytest

from dloshape.experiments.presets import MISMATCH_CABLES, with_stiffness
from dloshape.sim.cable import CABLES


@pytest.mark.parametrize("name", list(CABLES))
def test_a_new_stiffness_keeps_the_retardation_time(name: str) -> None:
    spec = CABLES[name]
    stiffer = with_stiffness(spec, 3 * spec.bend_stiffness)
    assert stiffer.bend_stiffness == 3 * spec.bend_stiffness
    assert stiffer.bend_damping / stiffer.bend_stiffness == pytest.approx(spec.bend_damping / spec.bend_stiffness)
    assert (stiffer.length, stiffer.mass, stiffer.nodes) == (spec.length, spec.mass, spec.nodes)


def test_the_mismatch_cables_scale_stiffness_and_damping_together() -> None:
    base = CABLES["original"]
    for name, factor in (("original_ei_x0.3", 0.3), ("original_ei_x3", 3.0)):
        spec = MISMATCH_CABLES[name]
        assert spec.bend_stiffness == base.bend_stiffness * factor
        assert spec.bend_damping == base.bend_damping * factor  # the values the journals were keyed on
