"""A second, independent referee for the simulated cable: the Kirchhoff rod, solved as a boundary-value problem.

The rod is inextensible and unshearable, straight and stress-free at rest, with isotropic bending
stiffness E*I and twist stiffness G*J = E*I (as our ball joints have), weight per length w, and both
ends clamped (position and full orientation). In the world frame, with arc length s, centre line r,
director frame R = (d1, d2, d3) (d3 the tangent), internal force n and moment m:

    r' = d3,   R' = [m / EI]x R,   n' = w e_z,   m' = -d3 x n.

(With G*J = E*I the moment is E*I times the Darboux vector in any frame.) :func:`equilibrium` finds
the static shape by shooting on the six unknowns n(0), m(0) from the left clamp so that the right
end meets its clamp in position and orientation. :func:`natural_frequencies` linearises the
dynamic equations about that equilibrium, for harmonic motion at angular frequency omega:

    dr' = dth x d3,   dth' = dm / EI + kappa x dth,   dn' = -omega^2 mu dr,
    dm' = -(dth x d3) x n - d3 x dn - omega^2 J_rot dth,

with mu the mass per length, kappa = m / EI, J_rot = rho I (1 + d3 d3^T) the cross-section's rotary
inertia per length, and dr = dth = 0 at both clamps. A natural frequency is an omega at which the
6 x 6 map from (dn(0), dm(0)) to (dr(L), dth(L)) is singular. Nothing here is discretised beyond the
ODE solver's tolerance, so it is a converged continuum reference, and it shares no code with the
simulator or with PyElastica.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, least_squares

FloatArray = NDArray[np.float64]
GRAVITY = 9.81
_TOL = {"rtol": 1e-10, "atol": 1e-13, "method": "DOP853"}


def _skew(v: FloatArray) -> FloatArray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


@dataclass(frozen=True)
class Rod:
    """A clamped Kirchhoff rod: length (m), radius (m), mass (kg), E*I (N m^2), gravity (m/s^2, along -z)."""

    length: float
    radius: float
    mass: float
    bend_stiffness: float
    gravity: float = GRAVITY

    @property
    def mu(self) -> float:
        return self.mass / self.length

    def statics(self, s: float, y: FloatArray) -> FloatArray:
        """Right-hand side of the static equations for the state (r, R row-major, n, m), 18 values."""
        rot = y[3:12].reshape(3, 3)
        n, m = y[12:15], y[15:18]
        kappa = m / self.bend_stiffness
        return np.concatenate([rot[:, 2], (_skew(kappa) @ rot).ravel(), [0.0, 0.0, self.mu * self.gravity],
                               -np.cross(rot[:, 2], n)])


@dataclass(frozen=True)
class Equilibrium:
    """A static equilibrium: the state at s = 0 (18 values) and how far it is from the shape it was sought near."""

    rod: Rod
    start: FloatArray
    deviation: float

    def points(self, arcs: FloatArray) -> FloatArray:
        """(K, 3) centre-line points at the given arc lengths."""
        arcs = np.asarray(arcs, dtype=np.float64)
        sol = solve_ivp(self.rod.statics, (0.0, self.rod.length), self.start, t_eval=arcs, **_TOL)
        return sol.y[:3].T


def _rotation_error(a: FloatArray, b: FloatArray) -> FloatArray:
    e = a.T @ b
    return 0.5 * np.array([e[2, 1] - e[1, 2], e[0, 2] - e[2, 0], e[1, 0] - e[0, 1]])


def _guess_from_shape(rod: Rod, arcs: FloatArray, vertices: FloatArray) -> FloatArray:
    """n(0), m(0) that best explain the polyline's bending moments (E*I times its curvature, no twist).

    m(s) = m(0) - (r(s) - r(0)) x n(0) - w integral_0^s (r'(t) x e_z) t dt is linear in the unknowns,
    so a least-squares fit over the interior vertices gives a start close to the nearby equilibrium.
    """
    tangents = np.diff(vertices, axis=0)
    spans = np.linalg.norm(tangents, axis=1)
    tangents /= spans[:, None]
    rows, rhs = [], []
    w = rod.mu * rod.gravity
    integral = np.zeros(3)
    for j in range(1, len(vertices) - 1):
        a, b = tangents[j - 1], tangents[j]
        axis = np.cross(a, b)
        sin = np.linalg.norm(axis)
        angle = np.arctan2(sin, a @ b)
        curvature = (axis / sin * angle if sin > 1e-12 else np.zeros(3)) / (0.5 * (spans[j - 1] + spans[j]))
        moment = rod.bend_stiffness * curvature
        integral += np.cross(a, [0.0, 0.0, 1.0]) * 0.5 * (arcs[j - 1] + arcs[j]) * spans[j - 1]
        # moment = m0 - skew(r - r0) n0 - w integral
        rows.append(np.hstack([-_skew(vertices[j] - vertices[0]), np.eye(3)]))
        rhs.append(moment + w * integral)
    solution, *_ = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)
    return np.asarray(solution, dtype=np.float64)


def equilibrium(rod: Rod, arcs: FloatArray, vertices: FloatArray, frame_start: FloatArray,
                frame_end: FloatArray, *, tries: int = 12, seed: int = 0) -> Equilibrium:
    """The rod's equilibrium nearest the polyline ``vertices`` (at arc lengths ``arcs``, first and last on the clamps).

    Args:
        rod: The rod.
        arcs: (K,) arc lengths of ``vertices`` from the left clamp, 0 ... length.
        vertices: (K, 3) the shape to start from and compare with, metres.
        frame_start: (3, 3) left clamp frame, columns (d1, d2, d3) with d3 the tangent into the rod.
        frame_end: (3, 3) right clamp frame, same convention (d3 pointing out of the rod).
        tries: Shooting starts (the first from a hanging-chain guess, the others random).
        seed: Seed of the random starts.

    Raises:
        RuntimeError: If no start converged.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    length, ei, w = rod.length, rod.bend_stiffness, rod.mu * max(rod.gravity, 1.0)

    def start(p: FloatArray) -> FloatArray:
        return np.concatenate([vertices[0], frame_start.ravel(), p[:3], p[3:]])

    def residual(p: FloatArray) -> FloatArray:
        end = solve_ivp(rod.statics, (0.0, length), start(p), **_TOL).y[:, -1]
        turn = _rotation_error(end[3:12].reshape(3, 3), frame_end)
        return np.concatenate([(end[:3] - vertices[-1]) / length, turn])

    rng = np.random.default_rng(seed)
    guesses = [_guess_from_shape(rod, np.asarray(arcs, dtype=np.float64), vertices),
               np.array([0.0, 0.0, -0.5 * w * length, 0.0, 0.0, 0.0])]
    guesses += [np.concatenate([rng.normal(0, w * length, 3), rng.normal(0, 2 * ei / length, 3)])
                for _ in range(tries - 2)]
    best: Equilibrium | None = None
    for guess in guesses:
        fit = least_squares(residual, guess, xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=400)
        if fit.cost > 1e-20:
            continue
        found = Equilibrium(rod, start(fit.x), 0.0)
        deviation = float(np.linalg.norm(found.points(arcs) - vertices, axis=1).max())
        if best is None or deviation < best.deviation:
            best = Equilibrium(rod, start(fit.x), deviation)
        if deviation < 0.01 * length:
            break
    if best is None:
        raise RuntimeError("no Kirchhoff equilibrium found from any start")
    return best


def end_map(eq: Equilibrium, omega2: float, upto: float | None = None) -> tuple[FloatArray, FloatArray]:
    """The linearised response at ``upto`` (default: the right end) to unit (dn, dm) at the clamped left end.

    Returns (the 6 x 6 map to (dr / L, dth) there, the full (12, 6) perturbation state (dr, dth, dn, dm)).
    Columns: dn(0) in units of the rod's weight, dm(0) in units of E*I / L.
    """
    rod = eq.rod
    ei, mu = rod.bend_stiffness, rod.mu
    rho_i = mu * rod.radius**2 / 4

    def rhs(s: float, y: FloatArray) -> FloatArray:
        base = y[:18]
        rot = base[3:12].reshape(3, 3)
        n, m = base[12:15], base[15:18]
        d3, kappa = rot[:, 2], m / ei
        p = y[18:].reshape(12, 6)
        dr, dth, dn, dm = p[:3], p[3:6], p[6:9], p[9:12]
        j_rot = rho_i * (np.eye(3) + np.outer(d3, d3))
        ddr = np.cross(dth.T, d3).T
        ddth = dm / ei + np.cross(kappa, dth.T).T
        ddn = -omega2 * mu * dr
        ddm = -np.cross(np.cross(dth.T, d3), n).T - np.cross(d3, dn.T).T - omega2 * j_rot @ dth
        return np.concatenate([rod.statics(s, base), np.concatenate([ddr, ddth, ddn, ddm]).ravel()])

    p0 = np.zeros((12, 6))
    # Force and moment columns scaled to the problem.
    p0[6:9, :3] = np.eye(3) * rod.mu * max(rod.gravity, 1.0) * rod.length
    p0[9:12, 3:] = np.eye(3) * ei / rod.length
    stop = rod.length if upto is None else upto
    sol = solve_ivp(rhs, (0.0, stop), np.concatenate([eq.start, p0.ravel()]), **_TOL)
    p = sol.y[18:, -1].reshape(12, 6)
    return np.vstack([p[:3] / rod.length, p[3:6]]), p


def natural_frequencies(eq: Equilibrium, fmax: float, *, fmin: float = 0.02, samples: int = 400) -> list[float]:
    """Natural frequencies (Hz) in [fmin, fmax]: sign changes of det of the end map on ``samples`` points,
    refined by Brent's method."""
    def det(freq: float) -> float:
        return float(np.linalg.det(end_map(eq, (2 * np.pi * freq) ** 2)[0]))

    grid = np.linspace(fmin, fmax, samples)
    values = [det(f) for f in grid]
    roots = []
    for a, b, da, db in zip(grid[:-1], grid[1:], values[:-1], values[1:], strict=True):
        if np.sign(da) != np.sign(db):
            roots.append(float(brentq(det, a, b, xtol=1e-6)))
    return roots


def mode_displacement(eq: Equilibrium, freq: float, arc: float) -> FloatArray:
    """(3,) displacement direction at arc length ``arc`` of the mode at ``freq`` (unit norm, sign arbitrary)."""
    end, _ = end_map(eq, (2 * np.pi * freq) ** 2)
    null = np.linalg.svd(end)[2][-1]
    _, p = end_map(eq, (2 * np.pi * freq) ** 2, upto=arc)
    dr = p[:3] @ null
    return dr / np.linalg.norm(dr)
