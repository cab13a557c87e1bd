"""The layering holds at run time: the control, model and training layers load no simulator."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

LOWER = ["dloshape", "dloshape.control", "dloshape.models", "dloshape.train", "dloshape.models.fast",
         "dloshape.data.windows", "dloshape.core", "dloshape.cable_spec", "dloshape.registration"]

IMPORT_IN_TURN = """
import importlib, json, sys
loaded = {}
for module in sys.argv[1:]:
    importlib.import_module(module)
    loaded[module] = "mujoco" in sys.modules
print(json.dumps(loaded))
"""


@pytest.fixture(scope="module")
def loads_mujoco() -> dict[str, bool]:
    """Whether importing each of ``LOWER`` loaded MuJoCo, from one fresh interpreter that imports them
    in turn (one interpreter, not nine: each costs seconds). A module that pulls MuJoCo in shows it at
    its own turn, since whatever the earlier ones loaded was checked free of it at theirs; once one
    loads it, the later ones read True too, so the first failure in ``LOWER``'s order is the culprit."""
    out = subprocess.run([sys.executable, "-c", IMPORT_IN_TURN, *LOWER], capture_output=True, text=True,
                         check=True, timeout=120)
    return json.loads(out.stdout)


@pytest.mark.parametrize("module", LOWER)
def test_importing_a_lower_layer_loads_no_mujoco(module: str, loads_mujoco: dict[str, bool]) -> None:
    assert loads_mujoco[module] is False, f"import {module} loaded MuJoCo"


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
