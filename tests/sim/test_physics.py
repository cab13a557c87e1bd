"""The simulated cable against an independent Cosserat rod (PyElastica, a test extra).

For every preset: the rod gets the cable's length, weight per length and E*I (G*J = E*I, as our
isotropic ball joints have; inextensible, as ours, see tests/sim/rod_reference.py), starts from our
settled shape with both ends clamped where and as our grippers hold them (positions and frames),
and relaxes. Its equilibrium must be our settled shape within 2 % of L. Then
its clamps follow our grippers' recorded paths of the pluck (dloshape.sim.modal), and the middle
node's out-of-plane ringing must have our f1 within 10 % wherever f1 is below the control rate's
Nyquist frequency (10 Hz at 20 fps).
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from dloshape import CABLES, EnvConfig
from dloshape.sim.modal import fit_damped_sine
from tests.sim.plucks import RECORD, settled_pluck

rod = pytest.importorskip("tests.sim.rod_reference", reason="PyElastica (the dev extra) is not installed")

pytestmark = pytest.mark.slow


@cache
def _rod_pluck(name: str) -> tuple[np.ndarray, np.ndarray]:
    """The rod relaxed from our settled shape (2 s), then driven along our grippers' paths.

    Returns ``(t, positions)`` as :func:`rod_reference.pluck`; ``positions[0]`` is the relaxed rod,
    so the statics test and the f1 test share one relaxation.
    """
    ours = settled_pluck(name)
    motion = ours.grip_times <= ours.motion_end + 1e-9
    return rod.pluck(ours.start_vertices, *_rod_args(name), ours.grip_times[motion], ours.grip_paths[motion, 0],
                     ours.grip_paths[motion, 1], RECORD, relax_duration=2.0, end_frames=ours.end_frames)


def _rod_args(name: str) -> tuple[float, float, float, float]:
    spec = CABLES[name]
    return spec.length, spec.diameter / 2, spec.mass, spec.bend_stiffness


def _node_fractions(name: str) -> np.ndarray:
    n = CABLES[name].n_nodes
    return (np.arange(n) + 0.5) / n


@pytest.mark.parametrize("name", list(CABLES))
def test_settled_shape_is_a_rod_equilibrium(name: str) -> None:
    ours = settled_pluck(name)
    settled = _rod_pluck(name)[1][0]
    fractions = _node_fractions(name)
    mine = rod.point_at_arc(ours.start_vertices, fractions)
    theirs = rod.point_at_arc(settled, fractions)
    deviation = float(np.linalg.norm(mine - theirs, axis=1).max())
    assert deviation < 0.02 * CABLES[name].length, f"{name}: {100 * deviation / CABLES[name].length:.2f} % of L"


@pytest.mark.parametrize("name", list(CABLES))
def test_first_mode_matches_the_rod(name: str) -> None:
    ours = settled_pluck(name)
    nyquist = 0.5 / EnvConfig().control_period
    if ours.f1 >= nyquist:
        pytest.skip(f"{name}: f1 = {ours.f1:.2f} Hz is above the control rate's Nyquist frequency")
    t, positions = _rod_pluck(name)
    middle = (CABLES[name].n_nodes // 2 + 0.5) / CABLES[name].n_nodes
    after = t > ours.motion_end + 1e-9
    offsets = rod.point_at_arc(positions[after], middle) @ ours.normal
    f1, _ = fit_damped_sine(t[after] - t[after][0], offsets - offsets[-1])
    assert ours.f1 == pytest.approx(f1, rel=0.10), f"{name}: ours {ours.f1:.3f} Hz, rod {f1:.3f} Hz"
