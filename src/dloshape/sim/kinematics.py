"""Inverse kinematics of the arms on the cell's own MuJoCo model (damped least squares), and the
circular-arc cable shape used to start an episode with both grippers in place.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from dloshape.errors import ConfigError

__all__ = ["rot_y", "sag_shape", "solve_ik"]


def rot_y(theta: float) -> np.ndarray:
    """3x3 rotation about the world y axis; its x column is the tangent (cos t, 0, -sin t)."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def sag_shape(lengths: np.ndarray | list[float] | tuple[float, ...], chord: float) -> np.ndarray:
    """Pitch of each segment of a symmetric sagging chain whose ends are ``chord`` apart.

    The segment whose centre is at arc fraction ``s`` points along pitch ``A * sin(2 * pi * s')``
    about +y (positive pitch goes down), with ``s'`` running from 0 at the first segment's centre
    to 1 at the last's, so both end segments are horizontal, the chain dips in the middle, and the
    amplitude ``A`` is chosen so the end points are ``chord`` apart.

    Args:
        lengths: (S,) segment lengths, metres.
        chord: End-to-end distance, metres.

    Returns:
        (S,) pitches in radians.
    """
    seg = np.asarray(lengths, dtype=float)
    length = float(seg.sum())
    if not 0 < chord <= length:
        raise ConfigError(f"chord must be in (0, length], got chord={chord}, length={length}")
    centres = np.cumsum(seg) - 0.5 * seg
    profile = np.sin(2 * np.pi * (centres - centres[0]) / (centres[-1] - centres[0]))
    lo, hi = 0.0, 2.4  # the chord shrinks monotonically with A on [0, 2.4]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if (seg * np.cos(mid * profile)).sum() > chord:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi) * profile


def solve_ik(model: mujoco.MjModel, data: mujoco.MjData, site: int, qpos_adr: np.ndarray, dof_adr: np.ndarray,
             joint_range: np.ndarray, target_pos: np.ndarray, target_rot: np.ndarray, q_init: np.ndarray,
             iterations: int = 300, tol: float = 1e-5, damping: float = 1e-3) -> tuple[np.ndarray, float]:
    """Damped-least-squares IK for one arm's site pose.

    Works on ``data`` in place (its qpos at the arm's addresses is overwritten with the solution);
    other joints keep their values. Kinematics only: no contacts, no dynamics.

    Returns:
        ``(q, error)``: the joint angles (6,) and the final pose error (position m + rotation rad).
    """
    q = np.array(q_init, dtype=float)
    jacp = np.zeros((3, model.nv))
    jacr = np.zeros((3, model.nv))
    err = np.inf
    for _ in range(iterations):
        data.qpos[qpos_adr] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        pos = data.site_xpos[site]
        rot = data.site_xmat[site].reshape(3, 3)
        e_pos = target_pos - pos
        e_rot = 0.5 * np.cross(rot.T, target_rot.T).sum(axis=0)
        e = np.concatenate([e_pos, e_rot])
        err = float(np.linalg.norm(e_pos) + np.linalg.norm(e_rot))
        if err < tol:
            break
        mujoco.mj_jacSite(model, data, jacp, jacr, site)
        jac = np.vstack([jacp[:, dof_adr], jacr[:, dof_adr]])
        dq = jac.T @ np.linalg.solve(jac @ jac.T + damping * np.eye(6), e)
        step = np.linalg.norm(dq)
        if step > 0.3:
            dq *= 0.3 / step
        q = np.clip(q + dq, joint_range[:, 0], joint_range[:, 1])
    data.qpos[qpos_adr] = q
    mujoco.mj_kinematics(model, data)
    return q, err
