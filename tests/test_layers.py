"""The layering holds at run time: the control, model and training layers load no simulator."""

from __future__ import annotations

import subprocess
import sys

import pytest


@pytest.mark.parametrize("module", ["dloshape", "dloshape.control", "dloshape.models", "dloshape.train",
                                    "dloshape.models.fast", "dloshape.data.windows", "dloshape.core",
                                    "dloshape.cable_spec", "dloshape.registration"])
def test_importing_a_lower_layer_loads_no_mujoco(module: str) -> None:
    code = f"import sys, {module}; print('mujoco' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.strip() == "False", f"import {module} loaded MuJoCo"


def test_the_top_level_still_gives_the_simulator() -> None:
    import dloshape
    import dloshape.cable_spec
    import dloshape.sim
    import dloshape.sim.cable

    assert dloshape.CABLES["original"].name == "original"
    # CableSpec lives on the ground floor; the old paths name the same class
    assert dloshape.CableSpec is dloshape.sim.CableSpec is dloshape.sim.cable.CableSpec is dloshape.cable_spec.CableSpec
    with pytest.raises(AttributeError, match="no attribute"):
        dloshape.no_such_name  # noqa: B018
