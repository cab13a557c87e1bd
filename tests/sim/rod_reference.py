"""Independent Cosserat-rod referee for the simulated cable, built on PyElastica.

The rod has the cable's length, weight and bending stiffness, is straight and stress-free at rest,
and is clamped at both ends (end node positions and end element directors fixed) where the
grippers hold the cable. :func:`relax` finds its static equilibrium under gravity; :func:`pluck`
then drives the clamped ends along prescribed gripper paths and records the free response.

Numerical choices (each one fixes a failure seen with a plain set-up):

* Stabilising filter. Our cable is thick for PyElastica: its radius (21.75 mm) is about twice
  the element length at 48 elements. Around a bent (pre-stressed) equilibrium the discrete
  Cosserat equations then have growing modes: rotation-dominated shear-rotation modes near the
  Timoshenko cut-off frequency (about 570 Hz here), growing at about 13/s whatever the time step
  (also at dt = 1e-5) and for any element count tried (20 to 96). With the light damping wanted
  for a pluck, or a uniform damping below several tens per second, they end in NaN within
  tenths of a second. A :class:`elastica.LaplaceDissipationFilter` of order 2, applied every
  step, removes them and barely damps the long-wave modes (damping ratio about 0.6 % at 1.7 Hz
  and 0.1 % at 8 Hz with 48 elements and dt = 5e-5). Its strength per second scales with 1/dt.
* Smooth start. The start shape is a clamped cubic spline through the given vertices. Resampling
  the raw polyline linearly puts all of its curvature into the old kinks (the discrete curvature
  alternates 0, 2 kappa, 0, ...), which starts violent element-scale oscillations (metres per
  second) on the first step.
* Clamp position. PyElastica clamps a whole end element; the free rod then starts at that
  element's centre. The end elements are therefore centred on the gripper points, with element
  length ``length / (K - 1)``, so that the free length between the clamp points is ``length``
  (without this a clamped-clamped beam rings about (1 + 2/K) high). Returned polylines run from
  clamp point to clamp point.
* Inextensible, unshearable. Our simulator and the Kirchhoff referee (tests/sim/kirchhoff.py)
  model an inextensible, unshearable rod, as suits a stranded cable, whose axial stiffness far
  exceeds what its bending stiffness implies for a solid rod. With PyElastica's solid-rod values
  (E = E*I / I, E*A = 4 E*I / r^2) a stubby rod shortens visibly where it is clamped with slack:
  at the clamped-clamped Euler load 4 pi^2 E*I / L^2 the axial strain is (pi r / L)^2, 7.5 % for
  the ``shorter`` preset (L / r = 11.5), which then settles on another, shorter rod's shape.
  The shear and axial stiffnesses are therefore raised by :func:`stiffening` so that this strain
  stays below :data:`MAX_AXIAL_STRAIN`; bending and twist stiffness are untouched.
* Clamp orientation. The end element directors are the cable's end segment frames where given
  (``end_frames``): a rod held by two grippers carries the twist the grippers impose, and a
  parallel-transported frame would clamp the right end at another angle about its tangent (a
  different boundary-value problem, with other equilibria). Interior directors are parallel-
  transported from the left clamp and turned about their tangents by a twist growing linearly in
  arc length to meet the right clamp; relaxation then distributes it. Without ``end_frames`` the
  directors are parallel-transported (no twist). Rest lengths are uniform, rest curvature and rest
  shear zero.
"""

from __future__ import annotations

from typing import Any

import elastica as ea
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

GRAVITY: FloatArray = np.array([0.0, 0.0, -9.81])
"""Gravitational acceleration (m/s^2), z up."""

MAX_DT = 5.0e-5
"""Largest time step (s) chosen automatically; see :func:`default_time_step`."""

RELAX_DAMPING = 20.0
"""Uniform damping rate (1/s) on velocities and angular velocities while relaxing."""

PLUCK_DAMPING = 0.0
"""Uniform damping rate (1/s) while the ends move and afterwards."""

MAX_AXIAL_STRAIN = 0.005
"""Largest axial strain at the clamped Euler load (see :func:`stiffening`)."""

FILTER_ORDER = 2
"""Order of the :class:`elastica.LaplaceDissipationFilter` applied every step (see module notes)."""


class _Simulator(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.Damping):
    """PyElastica simulator with constraints, forcing and damping."""


class MovingClamps(ea.ConstraintBase):
    """Both ends clamped: end nodes follow prescribed paths, end element directors stay fixed.

    PyElastica passes the captured start positions and directors of the constrained indices
    positionally (``constrained_position_idx=(0, -1)``, ``constrained_director_idx=(0, -1)``).

    Args:
        position_start: Captured position of node 0 (unused; the path defines it).
        position_end: Captured position of the last node (unused; the path defines it).
        director_start: Director matrix (3, 3) of element 0, held fixed.
        director_end: Director matrix (3, 3) of the last element, held fixed.
        times: Path sample times (T,), simulation time, increasing.
        left: Positions (T, 3) of node 0 at ``times``; held at the end samples outside.
        right: Positions (T, 3) of the last node at ``times``.
        **kwargs: Forwarded to :class:`elastica.ConstraintBase`.
    """

    def __init__(
        self,
        position_start: FloatArray,
        position_end: FloatArray,
        director_start: FloatArray,
        director_end: FloatArray,
        *,
        times: FloatArray,
        left: FloatArray,
        right: FloatArray,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        del position_start, position_end
        self._director_start = np.array(director_start, dtype=np.float64)
        self._director_end = np.array(director_end, dtype=np.float64)
        self._times = np.asarray(times, dtype=np.float64)
        self._left = np.asarray(left, dtype=np.float64)
        self._right = np.asarray(right, dtype=np.float64)

    def _position(self, path: FloatArray, time: float) -> FloatArray:
        """Piecewise-linear path position at ``time``."""
        return np.array([np.interp(time, self._times, path[:, i]) for i in range(3)])

    def _velocity(self, path: FloatArray, time: float) -> FloatArray:
        """Slope of the piecewise-linear path at ``time`` (zero outside the samples)."""
        if len(self._times) < 2 or time < self._times[0] or time >= self._times[-1]:
            return np.zeros(3)
        i = int(np.searchsorted(self._times, time, side="right")) - 1
        i = min(max(i, 0), len(self._times) - 2)
        return (path[i + 1] - path[i]) / (self._times[i + 1] - self._times[i])

    def constrain_values(self, system: Any, time: np.float64) -> None:
        """Set the end node positions and the end element directors.

        Args:
            system: The rod.
            time: Simulation time (s).
        """
        system.position_collection[:, 0] = self._position(self._left, float(time))
        system.position_collection[:, -1] = self._position(self._right, float(time))
        system.director_collection[..., 0] = self._director_start
        system.director_collection[..., -1] = self._director_end

    def constrain_rates(self, system: Any, time: np.float64) -> None:
        """Set the end node velocities to the path slopes and the end angular velocities to zero.

        Args:
            system: The rod.
            time: Simulation time (s).
        """
        system.velocity_collection[:, 0] = self._velocity(self._left, float(time))
        system.velocity_collection[:, -1] = self._velocity(self._right, float(time))
        system.omega_collection[:, 0] = 0.0
        system.omega_collection[:, -1] = 0.0


class ScheduledDamper(ea.DamperBase):
    """Uniform exponential damping of velocities and angular velocities, rate switched in time.

    Each step multiplies the rates by ``exp(-rate * dt)`` (unconditionally stable), with
    ``rate = rate_before`` for ``time < switch_time`` and ``rate_after`` from then on.

    Args:
        time_step: Integration time step (s).
        rate_before: Damping rate (1/s) before ``switch_time``.
        rate_after: Damping rate (1/s) from ``switch_time`` on.
        switch_time: Simulation time (s) of the switch.
        **kwargs: Forwarded to :class:`elastica.DamperBase`.
    """

    def __init__(
        self,
        time_step: float,
        rate_before: float,
        rate_after: float,
        switch_time: float,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        self._factor_before = float(np.exp(-rate_before * time_step))
        self._factor_after = float(np.exp(-rate_after * time_step))
        self._switch_time = float(switch_time)

    def dampen_rates(self, system: Any, time: np.float64) -> None:
        """Scale the rod's velocities and angular velocities.

        Args:
            system: The rod.
            time: Simulation time (s).
        """
        factor = self._factor_before if time < self._switch_time else self._factor_after
        system.velocity_collection *= factor
        system.omega_collection *= factor


def _clamped_spline(points: FloatArray, tangent_start: FloatArray, tangent_end: FloatArray, samples: int) -> FloatArray:
    """Sample a clamped cubic spline through ``points`` (chord-length parameter).

    Args:
        points: Vertices (N+1, 3), N >= 1.
        tangent_start: Unit tangent at the first vertex.
        tangent_end: Unit tangent at the last vertex.
        samples: Number of samples per spline piece.

    Returns:
        Dense points (N * samples + 1, 3) on the spline, ends included.
    """
    h = np.linalg.norm(np.diff(points, axis=0), axis=1)
    n = len(h)
    # Tridiagonal system for the second derivatives M_i (clamped end conditions).
    a = np.zeros((n + 1, n + 1))
    rhs = np.zeros((n + 1, 3))
    slope = np.diff(points, axis=0) / h[:, None]
    a[0, 0], a[0, 1] = 2.0 * h[0], h[0]
    rhs[0] = 6.0 * (slope[0] - tangent_start)
    a[n, n - 1], a[n, n] = h[-1], 2.0 * h[-1]
    rhs[n] = 6.0 * (tangent_end - slope[-1])
    for i in range(1, n):
        a[i, i - 1], a[i, i], a[i, i + 1] = h[i - 1], 2.0 * (h[i - 1] + h[i]), h[i]
        rhs[i] = 6.0 * (slope[i] - slope[i - 1])
    m = np.linalg.solve(a, rhs)
    u = np.linspace(0.0, 1.0, samples, endpoint=False)[None, :, None]  # (1, S, 1)
    hh = h[:, None, None]
    p0, p1 = points[:-1, None, :], points[1:, None, :]
    m0, m1 = m[:-1, None, :], m[1:, None, :]
    dense = (1 - u) * p0 + u * p1 + hh**2 / 6.0 * (((1 - u) ** 3 - (1 - u)) * m0 + (u**3 - u) * m1)
    return np.concatenate([dense.reshape(-1, 3), points[-1:]], axis=0)


def _resample_uniform(points: FloatArray, count: int) -> FloatArray:
    """Resample a polyline at ``count`` points uniformly spaced in arc length (ends kept)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    target = np.linspace(0.0, s[-1], count)
    return np.stack([np.interp(target, s, points[:, i]) for i in range(3)], axis=1)


def start_nodes(vertices: ArrayLike, elements: int) -> FloatArray:
    """Rod node positions for the start shape, clamped element centred on each gripper point.

    The free rod between the grippers is a clamped cubic spline through ``vertices`` (end
    tangents ``vertices[1] - vertices[0]`` and ``vertices[-1] - vertices[-2]``). With element
    length ``h = S / (elements - 1)`` (S the spline's arc length), interior node ``i`` sits at arc
    ``h / 2 + (i - 1) h`` and the end nodes sit ``h / 2`` outside the end vertices along the end
    tangents, so that the clamped end elements are centred on ``vertices[0]`` and
    ``vertices[-1]`` and point along the end tangents.

    Args:
        vertices: Polyline (N+1, 3), N >= 1.
        elements: Number of rod elements K >= 3.

    Returns:
        Node positions (K+1, 3).
    """
    pts = np.asarray(vertices, dtype=np.float64)
    t0 = pts[1] - pts[0]
    t0 /= np.linalg.norm(t0)
    t1 = pts[-1] - pts[-2]
    t1 /= np.linalg.norm(t1)
    dense = _clamped_spline(pts, t0, t1, 64)
    fine = _resample_uniform(dense, 2 * (elements - 1) + 1)  # nodes every h / 2
    h = float(np.linalg.norm(np.diff(fine, axis=0), axis=1).sum()) / (elements - 1)
    nodes = np.empty((elements + 1, 3))
    nodes[1:-1] = fine[1:-1:2]
    nodes[0], nodes[1] = pts[0] - 0.5 * h * t0, pts[0] + 0.5 * h * t0
    nodes[-1], nodes[-2] = pts[-1] + 0.5 * h * t1, pts[-1] - 0.5 * h * t1
    return nodes


def _clamp_polyline(nodes: FloatArray) -> FloatArray:
    """Free rod as a polyline from clamp point to clamp point: end nodes -> end element centres.

    Args:
        nodes: Rod node positions (..., K+1, 3).

    Returns:
        Same shape; the first and last points replaced by the end element centres.
    """
    out = np.array(nodes, dtype=np.float64, copy=True)
    out[..., 0, :] = 0.5 * (nodes[..., 0, :] + nodes[..., 1, :])
    out[..., -1, :] = 0.5 * (nodes[..., -1, :] + nodes[..., -2, :])
    return out


def _parallel_transport_directors(nodes: FloatArray) -> FloatArray:
    """Twist-free director frames along a polyline.

    Args:
        nodes: Node positions (K+1, 3).

    Returns:
        Directors (3, 3, K) in PyElastica layout: ``[row, component, element]`` with rows
        d1, d2, d3 and d3 the element tangent.
    """
    tangents = np.diff(nodes, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    k = len(tangents)
    first = tangents[0]
    helper = np.eye(3)[int(np.argmin(np.abs(first)))]
    d1 = np.zeros((k, 3))
    d1[0] = helper - (helper @ first) * first
    d1[0] /= np.linalg.norm(d1[0])
    for i in range(1, k):
        a, b = tangents[i - 1], tangents[i]
        axis = np.cross(a, b)
        sin, cos = np.linalg.norm(axis), float(a @ b)
        v = d1[i - 1]
        if sin > 1e-12:
            axis /= sin
            v = v * cos + np.cross(axis, v) * sin + axis * (axis @ v) * (1.0 - cos)
        v = v - (v @ b) * b
        d1[i] = v / np.linalg.norm(v)
    d2 = np.cross(tangents, d1)
    return np.stack([d1.T, d2.T, tangents.T])


def _twisted_directors(nodes: FloatArray, end_frames: ArrayLike) -> FloatArray:
    """Directors that start and end on the given clamp frames, twist spread linearly in arc length.

    Args:
        nodes: Node positions (K+1, 3).
        end_frames: (2, 3, 3) left and right clamp frames, columns (d1, d2, d3) in world
            coordinates, d3 along the end elements' tangents.

    Returns:
        Directors (3, 3, K) in PyElastica layout (see :func:`_parallel_transport_directors`).
    """
    frames = np.asarray(end_frames, dtype=np.float64)
    if frames.shape != (2, 3, 3):
        raise ValueError(f"end_frames must be (2, 3, 3), got {frames.shape}")
    directors = _parallel_transport_directors(nodes)
    tangents = directors[2].T  # (K, 3)
    for k, frame in ((0, frames[0]), (-1, frames[1])):
        if float(frame[:, 2] @ tangents[k]) < 0.999:
            raise ValueError("an end frame's d3 is not along its end element's tangent")
    # Rotate the parallel-transported frames so that element 0 carries the left frame's d1 ...
    d1, d2 = directors[0].T, directors[1].T  # (K, 3)
    start = np.arctan2(frames[0][:, 0] @ d2[0], frames[0][:, 0] @ d1[0])
    # ... and the last element the right frame's: the twist to spread is the remaining angle.
    end = np.arctan2(frames[1][:, 0] @ d2[-1], frames[1][:, 0] @ d1[-1])
    total = (end - start + np.pi) % (2.0 * np.pi) - np.pi
    angles = start + total * np.linspace(0.0, 1.0, len(tangents))[:, None]
    new_d1 = np.cos(angles) * d1 + np.sin(angles) * d2
    new_d2 = np.cross(tangents, new_d1)
    return np.stack([new_d1.T, new_d2.T, tangents.T])


def _make_rod(
    nodes: FloatArray, length: float, radius: float, mass: float, bend_stiffness: float, poisson: float,
    end_frames: ArrayLike | None = None,
) -> Any:
    """Cosserat rod with uniform rest lengths, zero rest strains, placed on ``nodes``.

    Linear density is ``mass / length``; the two half elements outside the clamp points add
    ``mass / (K - 1)`` that never moves relative to the grippers.
    """
    elements = len(nodes) - 1
    area = np.pi * radius**2
    inertia = np.pi * radius**4 / 4.0
    youngs = bend_stiffness / inertia
    directors = _parallel_transport_directors(nodes) if end_frames is None else _twisted_directors(nodes, end_frames)
    # K elements of length h = length / (K - 1): the clamped end elements are centred on the
    # grippers, so the free length between the clamp points (element centres) is ``length``.
    rod = ea.CosseratRod.straight_rod(
        elements,
        np.zeros(3),
        np.array([1.0, 0.0, 0.0]),
        np.array([0.0, 0.0, 1.0]),
        length * elements / (elements - 1),
        radius,
        mass / (area * length),
        youngs_modulus=youngs,
        shear_modulus=youngs / (2.0 * (1.0 + poisson)),
    )
    rod.shear_matrix *= stiffening(length, radius)
    rod.position_collection[...] = nodes.T
    rod.director_collection[...] = directors
    return rod


def stiffening(length: float, radius: float) -> float:
    """Factor on the solid rod's shear and axial stiffness that makes it inextensible to :data:`MAX_AXIAL_STRAIN`.

    The axial strain at the clamped-clamped Euler load, 4 pi^2 E*I / (L^2 E*A) = (pi r / L)^2 for
    a solid rod, divided by the factor stays below :data:`MAX_AXIAL_STRAIN` (factor >= 1).

    Args:
        length: Rod length (m).
        radius: Rod radius (m).
    """
    return max(1.0, (np.pi * radius / length) ** 2 / MAX_AXIAL_STRAIN)


def default_time_step(
    length: float, radius: float, mass: float, bend_stiffness: float, elements: int, poisson: float = 0.0
) -> float:
    """Time step ``min(MAX_DT, 0.8 / omega_max)``, 40 % of the position-Verlet limit 2 / omega_max.

    ``omega_max^2 = F ((2 c / h)^2 + 4 alpha G / (rho r^2))`` bounds the fastest mode: axial and
    bending waves at the element scale (c = sqrt(E / rho), h the element length) plus the
    shear-rotation cut-off (alpha = 27/28, PyElastica's shear factor), which dominates for thin
    rods; F is :func:`stiffening` (both come from the shear matrix it scales).

    Args:
        length: Rod length (m).
        radius: Rod radius (m).
        mass: Rod mass (kg).
        bend_stiffness: Bending stiffness E*I (N m^2).
        elements: Number of rod elements K.
        poisson: Poisson ratio setting the shear modulus.

    Returns:
        The time step (s).
    """
    youngs = bend_stiffness / (np.pi * radius**4 / 4.0)
    shear = youngs / (2.0 * (1.0 + poisson))
    density = mass / (np.pi * radius**2 * length)
    h = length / (elements - 1)
    omega_sq = stiffening(length, radius) * (4.0 * youngs / (density * h**2)
                                             + 4.0 * (27.0 / 28.0) * shear / (density * radius**2))
    return float(min(MAX_DT, 0.8 / np.sqrt(omega_sq)))


def _simulate(
    vertices: ArrayLike,
    length: float,
    radius: float,
    mass: float,
    bend_stiffness: float,
    *,
    poisson: float,
    gravity: ArrayLike,
    elements: int,
    relax_duration: float,
    relax_damping: float,
    damping: float,
    dt: float | None,
    filter_order: int,
    times: FloatArray | None,
    left_path: FloatArray | None,
    right_path: FloatArray | None,
    record: float,
    sample_dt: float,
    end_frames: ArrayLike | None,
) -> tuple[FloatArray, FloatArray, FloatArray, float]:
    """Relax, then optionally drive the ends; see :func:`relax` and :func:`pluck`.

    Returns:
        ``(relaxed, t, positions, drift)``: relaxed nodes (K+1, 3); sample times (F,) in the
        paths' time base and node positions (F, K+1, 3) (empty without paths); and the max node
        excursion (m) from the relaxed shape over the last 0.2 s of relaxation.
    """
    if dt is None:
        dt = default_time_step(length, radius, mass, bend_stiffness, elements, poisson)
    nodes = start_nodes(vertices, elements)
    rod = _make_rod(nodes, length, radius, mass, bend_stiffness, poisson, end_frames)
    p_left, p_right = nodes[0].copy(), nodes[-1].copy()
    n_relax = max(1, round(relax_duration / dt))
    t_switch = n_relax * dt
    if times is None or left_path is None or right_path is None:
        path_t = np.array([0.0, 1.0])
        left = np.stack([p_left, p_left])
        right = np.stack([p_right, p_right])
        n_move = 0
        t_start = 0.0
    else:
        t_start = float(times[0])
        path_t = t_switch + (times - times[0])
        left = p_left + (left_path - left_path[0])
        right = p_right + (right_path - right_path[0])
        n_move = round((times[-1] - times[0] + record) / dt)

    sim = _Simulator()
    sim.append(rod)
    sim.constrain(rod).using(
        MovingClamps,
        constrained_position_idx=(0, -1),
        constrained_director_idx=(0, -1),
        times=path_t,
        left=left,
        right=right,
    )
    sim.add_forcing_to(rod).using(ea.GravityForces, acc_gravity=np.array(gravity, dtype=np.float64))
    sim.dampen(rod).using(
        ScheduledDamper,
        time_step=dt,
        rate_before=relax_damping,
        rate_after=damping,
        switch_time=t_switch - 0.5 * dt,
    )
    if filter_order > 0:
        sim.dampen(rod).using(ea.LaplaceDissipationFilter, filter_order=filter_order)
    sim.finalize()
    stepper = ea.PositionVerlet()

    time = np.float64(0.0)
    window = round(min(0.2, relax_duration) / dt)
    every = max(1, round(sample_dt / dt))
    history: list[FloatArray] = []
    for i in range(n_relax):
        time = stepper.step(sim, time, dt)
        if i >= n_relax - window - 1 and (n_relax - 1 - i) % every == 0:
            history.append(rod.position_collection.T.copy())
    relaxed = rod.position_collection.T.copy()
    if not np.isfinite(relaxed).all():
        raise FloatingPointError("rod relaxation diverged (non-finite positions)")
    drift = float(max(np.linalg.norm(h - relaxed, axis=1).max() for h in history))

    t_out: list[float] = []
    frames: list[FloatArray] = []
    if n_move:
        t_out.append(t_start)
        frames.append(relaxed.copy())
        for i in range(1, n_move + 1):
            time = stepper.step(sim, time, dt)
            if i % every == 0:
                t_out.append(t_start + i * dt)
                frames.append(rod.position_collection.T.copy())
        if not np.isfinite(frames[-1]).all():
            raise FloatingPointError("rod simulation diverged (non-finite positions)")
    positions = np.array(frames) if frames else np.zeros((0, elements + 1, 3))
    return _clamp_polyline(relaxed), np.array(t_out), _clamp_polyline(positions), drift


def relax(
    vertices: ArrayLike,
    length: float,
    radius: float,
    mass: float,
    bend_stiffness: float,
    *,
    poisson: float = 0.0,
    gravity: ArrayLike = GRAVITY,
    elements: int = 48,
    duration: float = 1.5,
    damping: float = RELAX_DAMPING,
    dt: float | None = None,
    filter_order: int = FILTER_ORDER,
    end_frames: ArrayLike | None = None,
    info: dict[str, float] | None = None,
) -> FloatArray:
    """Static equilibrium of the clamped-clamped rod under gravity.

    The rod (E*I = ``bend_stiffness``, E = E*I / (pi r^4 / 4), G = E / (2 (1 + poisson)), so
    poisson 0 gives G*J = E*I; linear density ``mass / length``; straight and stress-free at rest)
    starts on a smooth curve through ``vertices`` and is clamped at ``vertices[0]`` and
    ``vertices[-1]`` with the polyline's end tangents (end elements centred there, directors
    fixed). It is integrated with heavy uniform damping plus the stabilising filter.

    Args:
        vertices: Cable polyline (N+1, 3) in metres, z up.
        length: Rod length (m).
        radius: Rod radius (m).
        mass: Rod mass (kg).
        bend_stiffness: Bending stiffness E*I (N m^2).
        poisson: Poisson ratio setting the shear modulus.
        gravity: Gravitational acceleration (3,) in m/s^2.
        elements: Number of rod elements K.
        duration: Simulated relaxation time (s).
        damping: Uniform damping rate (1/s) of velocities and angular velocities.
        dt: Time step (s); ``None`` picks :func:`default_time_step`.
        filter_order: Order of the Laplace dissipation filter applied every step (0: none).
        end_frames: (2, 3, 3) clamp frames (columns d1, d2, d3, d3 along the end tangents) of the
            left and right ends; ``None``: parallel-transported, untwisted (see module notes).
        info: If given, filled with ``"drift"``: the max node excursion (m) from the returned
            shape over the last 0.2 s of relaxation.

    Returns:
        Equilibrium polyline (K+1, 3) from clamp point to clamp point (first and last rows are
        ``vertices[0]`` and ``vertices[-1]``; segment lengths h/2, h, ..., h, h/2).

    Raises:
        FloatingPointError: If the integration diverged.
    """
    relaxed, _, _, drift = _simulate(
        vertices,
        length,
        radius,
        mass,
        bend_stiffness,
        poisson=poisson,
        gravity=gravity,
        elements=elements,
        relax_duration=duration,
        relax_damping=damping,
        damping=damping,
        dt=dt,
        filter_order=filter_order,
        times=None,
        left_path=None,
        right_path=None,
        record=0.0,
        sample_dt=1e-3,
        end_frames=end_frames,
    )
    if info is not None:
        info["drift"] = drift
    return relaxed


def pluck(
    vertices: ArrayLike,
    length: float,
    radius: float,
    mass: float,
    bend_stiffness: float,
    times: ArrayLike,
    left_path: ArrayLike,
    right_path: ArrayLike,
    record: float,
    *,
    poisson: float = 0.0,
    gravity: ArrayLike = GRAVITY,
    elements: int = 48,
    relax_duration: float = 1.5,
    relax_damping: float = RELAX_DAMPING,
    damping: float = PLUCK_DAMPING,
    dt: float | None = None,
    filter_order: int = FILTER_ORDER,
    sample_dt: float = 1e-3,
    end_frames: ArrayLike | None = None,
    info: dict[str, float] | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Relax the rod (as :func:`relax`), then move its clamped ends along gripper paths.

    The clamp points follow ``left_path``/``right_path`` as displacements from the paths' first
    samples (piecewise linear in time, held after the last sample); the end element directors
    stay fixed. The uniform damping drops to ``damping`` when the motion starts; the
    stabilising filter stays on (with the defaults the only dissipation, see module notes).

    Args:
        vertices: Cable polyline (N+1, 3) in metres, z up.
        length: Rod length (m).
        radius: Rod radius (m).
        mass: Rod mass (kg).
        bend_stiffness: Bending stiffness E*I (N m^2).
        times: Path sample times (T,), increasing (s).
        left_path: Absolute left gripper positions (T, 3).
        right_path: Absolute right gripper positions (T, 3).
        record: Time (s) to keep simulating after the last path sample.
        poisson: Poisson ratio setting the shear modulus.
        gravity: Gravitational acceleration (3,) in m/s^2.
        elements: Number of rod elements K.
        relax_duration: Simulated relaxation time (s) before the motion.
        relax_damping: Uniform damping rate (1/s) while relaxing.
        damping: Uniform damping rate (1/s) during and after the motion.
        dt: Time step (s); ``None`` picks :func:`default_time_step`.
        filter_order: Order of the Laplace dissipation filter applied every step (0: none).
        sample_dt: Output sampling interval (s), rounded to a multiple of ``dt``.
        end_frames: Clamp frames, as for :func:`relax`.
        info: If given, filled with ``"drift"`` (see :func:`relax`).

    Returns:
        ``(t, positions)``: times (F,) in the paths' time base, from ``times[0]`` (the relaxed
        state) to ``times[-1] + record``, and polylines (F, K+1, 3) as returned by :func:`relax`.

    Raises:
        FloatingPointError: If the integration diverged.
    """
    t_arr = np.asarray(times, dtype=np.float64)
    left = np.asarray(left_path, dtype=np.float64)
    right = np.asarray(right_path, dtype=np.float64)
    if t_arr.ndim != 1 or left.shape != (len(t_arr), 3) or right.shape != (len(t_arr), 3):
        raise ValueError("times must be (T,), left_path and right_path (T, 3)")
    _, t_out, positions, drift = _simulate(
        vertices,
        length,
        radius,
        mass,
        bend_stiffness,
        poisson=poisson,
        gravity=gravity,
        elements=elements,
        relax_duration=relax_duration,
        relax_damping=relax_damping,
        damping=damping,
        dt=dt,
        filter_order=filter_order,
        times=t_arr,
        left_path=left,
        right_path=right,
        record=record,
        sample_dt=sample_dt,
        end_frames=end_frames,
    )
    if info is not None:
        info["drift"] = drift
    return t_out, positions


def point_at_arc(positions: ArrayLike, fraction: ArrayLike) -> FloatArray:
    """Point(s) at given arc-length fraction(s) along a polyline or a series of polylines.

    Args:
        positions: Nodes (N+1, 3), or (T, N+1, 3) for a time series.
        fraction: Arc-length fraction(s) in [0, 1], scalar or (F,).

    Returns:
        Shape ``positions.shape[:-2] + fraction.shape + (3,)``, linearly interpolated in arc.
    """
    pos = np.asarray(positions, dtype=np.float64)
    frac = np.asarray(fraction, dtype=np.float64)
    flat = pos.reshape(-1, pos.shape[-2], 3)
    out = np.empty((len(flat), *frac.shape, 3))
    for i, p in enumerate(flat):
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        s /= s[-1]
        for c in range(3):
            out[i, ..., c] = np.interp(frac, s, p[:, c])
    return out.reshape(pos.shape[:-2] + frac.shape + (3,))
