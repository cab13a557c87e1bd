"""First-mode frequency and damping of a cable in the cell, measured by a pluck.

The pluck (the protocol of issue 10, used by ``dloshape cables``): from the nominal start, settled,
both grippers translate together out of the cable's plane (world +y at the nominal start) at
``speed`` for ``duration`` seconds (resolved-rate commands, no rotation), then the arms stop. The
out-of-plane coordinate of the middle node is then recorded at every physics step for ``record``
seconds, and a damped sinusoid ``A exp(-zeta w t) cos(w sqrt(1 - zeta^2) t + phi) + c`` is fitted
to it. ``f1 = w / (2 pi)`` is the undamped natural frequency and ``zeta1`` the damping ratio of
the dominant out-of-plane mode. A motion that does not swing past its rest position at least
twice is reported as ``rings = False``: a creeping, over-damped cable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from dloshape.errors import ConfigError
from dloshape.sim.cable import CableSpec
from dloshape.sim.env import DualArmCableEnv, EnvConfig

__all__ = ["PluckResult", "fit_damped_sine", "pluck"]


@dataclass(frozen=True)
class PluckResult:
    """What a pluck measured.

    Attributes:
        f1: Undamped natural frequency of the fitted mode, Hz.
        zeta1: Its damping ratio (>= 1: over-damped).
        rings: Whether the middle node swung past its rest position at least twice.
        times: (T,) seconds since the arms stopped.
        offsets: (T,) out-of-plane offset of the middle node from its final position, metres.
        grip_times: (G,) seconds since the start of the motion, at every physics step of the motion
            and the recording.
        grip_paths: (G, 2, 3) gripper positions (left, right) at those times.
        motion_end: Seconds from the start of the motion to the arms' stop (the recording's t = 0).
        normal: (3,) the out-of-plane direction the offsets are measured along.
        start_vertices: (S + 1, 3) segment end points of the settled cable before the motion.
        end_gap_rest: Distance of the held right end from its gripper at rest, metres.
        end_frames: (2, 3, 3) frames of the first and last cable segments before the motion:
            columns are two cross-section axes and the tangent (d1, d2, d3), in world coordinates.
            Together with ``start_vertices`` they are the clamped boundary-value problem a rod
            reference needs (positions and orientations of both held ends).
    """

    f1: float
    zeta1: float
    rings: bool
    times: np.ndarray
    offsets: np.ndarray
    grip_times: np.ndarray
    grip_paths: np.ndarray
    motion_end: float
    normal: np.ndarray
    start_vertices: np.ndarray
    end_gap_rest: float
    end_frames: np.ndarray


def fit_damped_sine(t: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Fit ``A exp(-zeta w t) cos(w_d t + phi) + c`` to ``y(t)``; returns (f1 in Hz, zeta).

    The start frequency is the zero-padded FFT peak; ``zeta`` is bounded to [0, 2].
    """
    from scipy.optimize import curve_fit

    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.shape != y.shape or t.size < 16:
        raise ConfigError("fit_damped_sine needs matching arrays of at least 16 samples")
    dt = float(t[1] - t[0])
    pad = 16 * t.size
    spectrum = np.abs(np.fft.rfft(y - y.mean(), pad))
    freqs = np.fft.rfftfreq(pad, dt)
    guess = float(freqs[1 + int(np.argmax(spectrum[1:]))])

    def model(tt: np.ndarray, amp: float, zeta: float, freq: float, phase: float, offset: float) -> np.ndarray:
        w = 2 * math.pi * freq
        wd = w * math.sqrt(max(1.0 - zeta * zeta, 1e-9))
        return amp * np.exp(-zeta * w * tt) * np.cos(wd * tt + phase) + offset

    lower = [-np.inf, 0.0, 0.01, -np.inf, -np.inf]
    upper = [np.inf, 2.0, 0.5 / dt, np.inf, np.inf]
    best: tuple[float, float, float] | None = None
    for zeta0 in (0.05, 0.3, 0.9):
        try:
            params, _ = curve_fit(model, t, y, p0=[y[0] - y[-1], zeta0, max(guess, 0.1), 0.0, y[-1]],
                                  bounds=(lower, upper),
                                  maxfev=20000)
        except RuntimeError:
            continue
        residual = float(np.sum((model(t, *params) - y) ** 2))
        if best is None or residual < best[0]:
            best = (residual, float(params[2]), float(params[1]))
    if best is None:
        return float("nan"), float("nan")
    return best[1], best[2]


def pluck(cable: CableSpec | str, config: EnvConfig | None = None, *, settle: float = 2.0, speed: float = 0.13,
          duration: float = 0.5, record: float = 3.0) -> PluckResult:
    """Pluck ``cable`` in the simulated cell and measure its first out-of-plane mode.

    Args:
        cable: A :class:`CableSpec` or preset name.
        config: Episode and scene settings (its ``settle_time`` is replaced by ``settle``).
        settle: Seconds the nominal start settles before the motion.
        speed: Gripper speed out of the plane, m/s.
        duration: Seconds of motion.
        record: Seconds recorded after the arms stop.
    """
    import dataclasses

    if not (speed > 0 and duration > 0 and record > 0 and settle >= 0):
        raise ConfigError("pluck needs speed, duration and record > 0 and settle >= 0")
    base = config or EnvConfig()
    env = DualArmCableEnv(cable, config=dataclasses.replace(base, settle_time=settle))
    obs = env.reset()
    m, d = env.model, env.data
    weights = env.node_weights[env.n_nodes // 2]
    start_vertices = env.cable_vertices()
    end_frames = np.stack([_segment_frame(env, 0), _segment_frame(env, env.cable.segments - 1)])
    grips = env.grip_positions()
    chord = grips[1] - grips[0]
    # The out-of-plane direction: horizontal and normal to the chord (world y at the nominal start).
    normal = np.cross([0.0, 0.0, 1.0], chord)
    normal /= np.linalg.norm(normal)
    twists = np.zeros((2, 6))
    twists[:, :3] = speed * normal
    grip_times, grip_paths = [0.0], [grips]
    for _ in range(max(1, round(duration / env.control_period))):
        # The servo's two actuators (integrated position, velocity feed-forward) get the command, as
        # in DualArmCableEnv.step; here the physics is stepped one step at a time to record the grips.
        u = env.twist_to_command(twists)
        d.ctrl[: len(u)] = u
        d.ctrl[len(u):] = u
        for _ in range(env.substeps):
            mujoco.mj_step(m, d)
            grip_times.append(grip_times[-1] + m.opt.timestep)
            grip_paths.append(env.grip_positions())
    env.stop()
    motion_end = grip_times[-1]
    n = round(record / m.opt.timestep)
    offsets = np.empty(n)
    for i in range(n):
        mujoco.mj_step(m, d)
        offsets[i] = float(weights @ env.cable_vertices() @ normal)
        grip_times.append(grip_times[-1] + m.opt.timestep)
        grip_paths.append(env.grip_positions())
    if not (np.isfinite(offsets).all() and env._finite()):
        raise ConfigError(f"the pluck of cable {env.cable.name!r} diverged")
    times = np.arange(n) * m.opt.timestep
    offsets = offsets - offsets[-1]
    f1, zeta1 = fit_damped_sine(times, offsets)
    # Ringing: at least two swings past rest, each larger than 2 % of the largest offset.
    signs = np.sign(offsets[np.abs(offsets) > 0.02 * np.abs(offsets).max()])
    rings = bool(np.count_nonzero(signs[1:] != signs[:-1]) >= 2)
    return PluckResult(f1=f1, zeta1=zeta1, rings=rings, times=times, offsets=offsets,
                       grip_times=np.asarray(grip_times), grip_paths=np.asarray(grip_paths),
                       motion_end=motion_end, normal=normal,
                       start_vertices=start_vertices, end_gap_rest=obs.end_gap, end_frames=end_frames)


def _segment_frame(env: DualArmCableEnv, segment: int) -> np.ndarray:
    """World frame (columns d1, d2, d3; d3 the tangent, the segment body's x axis) of one cable segment."""
    x = env.data.xmat[env.model.body(f"cable/B{segment}").id].reshape(3, 3)
    return np.stack([x[:, 1], x[:, 2], x[:, 0]], axis=1)
