"""The simulated cable against an independent Cosserat rod (PyElastica, a test extra).

For every preset: the rod gets the cable's length, weight per length and E*I (G*J = E*I, as our
isotropic ball joints have), starts from our settled shape with both ends clamped where our
grippers hold them, and relaxes. Its equilibrium must be our settled shape within 2 % of L. Then
its clamps follow our grippers' recorded paths of the pluck (dloshape.sim.modal), and the middle
node's out-of-plane ringing must have our f1 within 10 % wherever f1 is below the control rate's
Nyquist frequency (10 Hz at 20 fps).
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from dloshape import CABLES, EnvConfig
from dloshape.sim.modal import PluckResult, fit_damped_sine, pluck

rod = pytest.importorskip("tests.sim.rod_reference", reason="PyElastica (the dev extra) is not installed")

pytestmark = pytest.mark.slow
RECORD = 3.0

# Known disagreements with the rod (measured 2026-12-15, issue 10 stays open on them), both for the
# stubbiest preset (L / r = 11.5). The rod relaxes from our settled shape to a shape 5.7 % of L
# away, while the Kirchhoff rod of tests/sim/kirchhoff.py finds ours an equilibrium within 0.42 %;
# its f1 then belongs to another shape. (With the arms' earlier soft servos, real_original and
# real_less_nodes rang 10 and 22 % below the rod; the servos' springs were part of the mode.)
_STATICS_KNOWN = {"shorter": "5.7 % of L; ours is a Kirchhoff equilibrium within 0.42 %"}
_F1_KNOWN = {"shorter": "ours 2.04 Hz, rod 2.73 Hz (on the rod's own, different equilibrium)"}


def _known(table: dict[str, str]) -> list[object]:
    return [pytest.param(name, marks=pytest.mark.xfail(reason=table[name], strict=True)) if name in table else name
            for name in CABLES]


@cache
def _ours(name: str) -> PluckResult:
    return pluck(name, record=RECORD)


def _rod_args(name: str) -> tuple[float, float, float, float]:
    spec = CABLES[name]
    return spec.length, spec.diameter / 2, spec.mass, spec.bend_stiffness


def _node_fractions(name: str) -> np.ndarray:
    n = CABLES[name].n_nodes
    return (np.arange(n) + 0.5) / n


@pytest.mark.parametrize("name", _known(_STATICS_KNOWN))
def test_settled_shape_is_a_rod_equilibrium(name: str) -> None:
    ours = _ours(name)
    settled = rod.relax(ours.start_vertices, *_rod_args(name), duration=2.0)
    fractions = _node_fractions(name)
    mine = rod.point_at_arc(ours.start_vertices, fractions)
    theirs = rod.point_at_arc(settled, fractions)
    deviation = float(np.linalg.norm(mine - theirs, axis=1).max())
    assert deviation < 0.02 * CABLES[name].length, f"{name}: {100 * deviation / CABLES[name].length:.2f} % of L"


@pytest.mark.parametrize("name", _known(_F1_KNOWN))
def test_first_mode_matches_the_rod(name: str) -> None:
    ours = _ours(name)
    nyquist = 0.5 / EnvConfig().control_period
    if ours.f1 >= nyquist:
        pytest.skip(f"{name}: f1 = {ours.f1:.2f} Hz is above the control rate's Nyquist frequency")
    motion = ours.grip_times <= ours.motion_end + 1e-9
    t, positions = rod.pluck(ours.start_vertices, *_rod_args(name), ours.grip_times[motion],
                             ours.grip_paths[motion, 0], ours.grip_paths[motion, 1], RECORD, relax_duration=2.0)
    middle = (CABLES[name].n_nodes // 2 + 0.5) / CABLES[name].n_nodes
    after = t > ours.motion_end + 1e-9
    offsets = rod.point_at_arc(positions[after], middle) @ ours.normal
    f1, _ = fit_damped_sine(t[after] - t[after][0], offsets - offsets[-1])
    assert ours.f1 == pytest.approx(f1, rel=0.10), f"{name}: ours {ours.f1:.3f} Hz, rod {f1:.3f} Hz"
