"""The simulated cable against the Kirchhoff rod solved as a boundary-value problem (tests/sim/kirchhoff.py).

The referee is checked first on an analytic case (the straight clamped-clamped beam), then every
preset's settled shape in the cell must be one of its equilibria within 2 % of L, and our pluck's
f1 must be its first out-of-plane natural frequency on that same shape within 10 %.
"""

from __future__ import annotations

import dataclasses
import math
from functools import cache

import numpy as np
import pytest
from scipy.optimize import brentq

from dloshape import CABLES, EnvConfig
from dloshape.sim.env import DualArmCableEnv
from tests.sim import kirchhoff
from tests.sim.plucks import settled_pluck

pytestmark = pytest.mark.slow
NYQUIST = 0.5 / EnvConfig().control_period

def test_straight_clamped_beam_without_gravity_is_euler_bernoulli() -> None:
    rod = kirchhoff.Rod(length=0.5, radius=0.02, mass=0.03, bend_stiffness=0.02, gravity=0.0)
    arcs = np.linspace(0.0, rod.length, 5)
    straight = np.stack([arcs, np.zeros(5), np.zeros(5)], axis=1)
    frame = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # d1 = y, d2 = z, d3 = x
    # Unloaded: an inextensible straight rod between fixed clamps carries any axial force, so the
    # shooting problem is degenerate here; take the stress-free state itself.
    eq = kirchhoff.Equilibrium(rod, np.concatenate([straight[0], frame.ravel(), np.zeros(6)]), 0.0)
    np.testing.assert_allclose(eq.points(arcs), straight, atol=1e-9)
    # Euler-Bernoulli clamped-clamped: (4.730^2 / 2 pi) sqrt(EI / mu L^4), the rotary inertia lowers
    # it by (r k / 2)^2 / 2 ~ 0.4 % here; the same frequency twice (bending in y and in z).
    expected = 4.7300**2 / (2 * math.pi) * math.sqrt(rod.bend_stiffness / (rod.mu * rod.length**4))
    # Straight, the map is singular at every frequency along the axis (an inextensible rod cannot move
    # its end axially) and the two bending planes are degenerate, so take bending in the x-y plane
    # alone: rows (dr_y, dth_z), columns (dn_y, dm_z).
    def det(freq: float) -> float:
        full = kirchhoff.end_map(eq, (2 * math.pi * freq) ** 2)[0]
        return float(np.linalg.det(full[np.ix_([1, 5], [1, 5])]))

    grid = np.linspace(0.5, 1.5 * expected, 60)
    values = [det(f) for f in grid]
    roots = [brentq(det, a, b) for a, b, da, db in zip(grid[:-1], grid[1:], values[:-1], values[1:], strict=True)
             if np.sign(da) != np.sign(db)]
    assert roots, "no natural frequency found"
    assert roots[0] == pytest.approx(expected, rel=0.01)


@cache
def _settled(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Arc lengths, vertices, left and right clamp frames, and the out-of-plane normal at the nominal start."""
    env = DualArmCableEnv(name, config=dataclasses.replace(EnvConfig(), settle_time=2.0))
    env.reset()
    m, d = env.model, env.data

    def frame(body: int) -> np.ndarray:
        x = d.xmat[m.body(f"cable/B{body}").id].reshape(3, 3)
        return np.stack([x[:, 1], x[:, 2], x[:, 0]], axis=1)  # body x is the cable's tangent

    grips = env.grip_positions()
    normal = np.cross([0.0, 0.0, 1.0], grips[1] - grips[0])
    return (np.asarray(env.cable.segment_ends), env.cable_vertices(), frame(0), frame(env.cable.segments - 1),
            normal / np.linalg.norm(normal))


@cache
def _equilibrium(name: str) -> kirchhoff.Equilibrium:
    spec = CABLES[name]
    arcs, vertices, start, end, _ = _settled(name)
    rod = kirchhoff.Rod(spec.length, spec.diameter / 2, spec.mass, spec.bend_stiffness)
    return kirchhoff.equilibrium(rod, arcs, vertices, start, end)


@pytest.mark.parametrize("name", list(CABLES))
def test_settled_shape_is_a_kirchhoff_equilibrium(name: str) -> None:
    eq = _equilibrium(name)
    assert eq.deviation < 0.02 * CABLES[name].length, f"{name}: {100 * eq.deviation / CABLES[name].length:.2f} % of L"


@pytest.mark.parametrize("name", list(CABLES))
def test_first_out_of_plane_mode_matches_kirchhoff(name: str) -> None:
    ours = settled_pluck(name)
    if ours.f1 >= NYQUIST:
        pytest.skip(f"{name}: f1 = {ours.f1:.2f} Hz is above the control rate's Nyquist frequency")
    eq = _equilibrium(name)
    normal = _settled(name)[4]
    middle = CABLES[name].length / 2
    # The scan costs one boundary-value solve per sample: 60 samples from 0.4 to 2 f1 (1.6 % of f1
    # apart) find every mode there, and the test stays within the suite's time.
    out_of_plane = [f for f in kirchhoff.natural_frequencies(eq, 2.0 * ours.f1, fmin=0.4 * ours.f1, samples=60)
                    if abs(kirchhoff.mode_displacement(eq, f, middle) @ normal) > 0.7]
    assert out_of_plane, f"{name}: no out-of-plane mode between {0.4 * ours.f1:.2f} and {2.0 * ours.f1:.2f} Hz"
    assert ours.f1 == pytest.approx(out_of_plane[0], rel=0.10), \
        f"{name}: ours {ours.f1:.3f} Hz, Kirchhoff {out_of_plane[0]:.3f} Hz"
