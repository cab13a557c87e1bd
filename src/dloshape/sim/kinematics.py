"""Kinematics of the arms on the cell's own MuJoCo model: inverse kinematics (damped least squares),
the grippers' frames and the resolved rate (:class:`ArmKinematics`, shared by the simulator and the
real cell), and the circular-arc cable shape used to start an episode with both grippers in place.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from dloshape.core import N_JOINTS
from dloshape.errors import ConfigError

if TYPE_CHECKING:
    from dloshape.sim.scene import CellIndex

__all__ = ["ArmKinematics", "rot_y", "sag_shape", "solve_ik"]


class ArmKinematics:
    """The grippers' frames and the resolved rate of both arms, on the cell's MuJoCo model.

    Args:
        model, index: The cell's model and its index (``sim.scene.build_scene``).
        lowest, highest: (12,) the joint angles no command may take a joint past (the limits less
            the cell's margin), rad.
        data: The state whose kinematics are read: the simulator's own (kept current by its steps),
            or ``None``: a scratch copy, set from measured joints with :meth:`set_joints` (a real cell).
    """

    def __init__(self, model: mujoco.MjModel, index: CellIndex, lowest: np.ndarray, highest: np.ndarray,
                 data: mujoco.MjData | None = None):
        self.model, self.index = model, index
        self.lowest, self.highest = np.asarray(lowest, dtype=float), np.asarray(highest, dtype=float)
        if self.lowest.shape != (N_JOINTS,) or self.highest.shape != (N_JOINTS,):
            raise ConfigError(f"joint bounds must be ({N_JOINTS},) arrays")
        self.data = data if data is not None else mujoco.MjData(model)
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))

    def set_joints(self, joints: np.ndarray) -> None:
        """Put the arms at ``joints`` (12,) rad and compute the kinematics there (a scratch state only)."""
        q = np.asarray(joints, dtype=float)
        if q.shape != (N_JOINTS,) or not np.isfinite(q).all():
            raise ConfigError(f"joint angles must be a finite ({N_JOINTS},) array, got shape {q.shape}")
        self.data.qpos[self.index.arm_qpos] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)  # the Jacobians read the motion axes (cdof) it computes

    def joint_positions(self) -> np.ndarray:
        return self.data.qpos[self.index.arm_qpos].copy()

    def grip_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """The gripper points (2, 3) and their orientations (2, 3, 3, columns: the gripper's axes in the
        world frame), left then right."""
        sites = list(self.index.grip_sites)
        return self.data.site_xpos[sites].copy(), self.data.site_xmat[sites].reshape(2, 3, 3).copy()

    def twist_to_command(self, twists: np.ndarray, damping: float = 1e-4, limit_zone: float = 0.0) -> np.ndarray:
        """Joint velocities (12,) that move the two grippers with the given twists (resolved rate).

        Args:
            twists: (2, 6) per gripper: linear velocity (m/s) then angular velocity (rad/s), world frame.
            damping: Damping of the least-squares inverse (keeps it finite near singularities).
            limit_zone: rad. A joint closer than this to its bound, and moving towards it, is weighted
                out of the solution, the more the closer (weighted least norm, Chan and Dubey, IEEE
                T-RA 1995, with the weight (zone / room)^2): the grippers then follow the twist as
                well as the other joints can, rather than drive the joint into its limit. 0: the
                plain damped least squares.
        """
        tw = np.asarray(twists, dtype=float)
        if tw.shape != (2, 6) or not np.isfinite(tw).all():
            raise ConfigError(f"twists must be a finite (2, 6) array, got shape {tw.shape}")
        if not 0 <= limit_zone < np.inf:
            raise ConfigError(f"limit_zone must be >= 0 rad, got {limit_zone}")
        m, d, idx = self.model, self.data, self.index
        jacp, jacr = self._jacp, self._jacr
        u = np.zeros(N_JOINTS)
        q = self.joint_positions()
        for k in range(2):
            mujoco.mj_jacSite(m, d, jacp, jacr, idx.grip_sites[k])
            arm = slice(6 * k, 6 * k + 6)
            dofs = idx.arm_dof[arm]
            jac = np.vstack([jacp[:, dofs], jacr[:, dofs]])
            qd = jac.T @ np.linalg.solve(jac @ jac.T + damping * np.eye(6), tw[k])
            if limit_zone > 0:
                room = np.where(qd > 0, self.highest[arm] - q[arm], q[arm] - self.lowest[arm])
                near = room < limit_zone
                if near.any():
                    inverse_weight = np.where(near, (np.maximum(room, 0.0) / limit_zone) ** 2, 1.0)
                    weighted = jac * inverse_weight  # J W^-1
                    qd = inverse_weight * (jac.T @ np.linalg.solve(weighted @ jac.T + damping * np.eye(6), tw[k]))
            u[arm] = qd
        return u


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
