"""The simulated cell as an environment: ``reset()`` and ``step(u)`` with joint-velocity commands.

Glossary: N cable nodes, A = 12 command entries (left arm's 6 joint velocities, then the right's).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from dloshape.core import D_L_RATIO, DEFAULT_COMMAND_BOUND, N_JOINTS, Observation, Status
from dloshape.errors import ConfigError, SimulationDivergedError
from dloshape.sim.cable import CABLES, CableSpec
from dloshape.sim.kinematics import ArmKinematics, rot_y, sag_shape, solve_ik
from dloshape.sim.mujoco_log import mujoco_warnings_kept
from dloshape.sim.scene import CellIndex, SceneConfig, build_scene

# Observation, Status, N_JOINTS and DEFAULT_COMMAND_BOUND live in dloshape.core (shared by every
# cell, the controller and the data); they are re-exported here for code written against sim.env.
__all__ = ["DEFAULT_COMMAND_BOUND", "N_JOINTS", "DualArmCableEnv", "EnvConfig", "Observation", "Status"]

# IK seeds (elbow-up branches) for the default mount; found by random-restart IK on the cell.
_IK_SEEDS = (np.array([-2.0, -1.6, 1.6, 1.1, 1.4, -2.0]), np.array([0.35, 0.0, 1.55, 2.7, -1.4, 1.26]))


@dataclass(frozen=True)
class EnvConfig:
    """Settings of the simulated cell's episode logic.

    Attributes:
        control_period: Seconds one ``step`` lasts (1/20 s: the dataset's 20 fps).
        max_joint_speed: Velocity bound applied to every command entry, rad/s (180 deg/s).
        joint_limit_margin: Commands are clipped so no joint setpoint comes closer than this to a
            joint limit, rad; reaching it sets ``Status.joint_limit``.
        overextension_ratio: d_L as a fraction of the cable length. ``Status.overextended`` is set
            when the grippers holding the two ends are d_L or more apart, or when the held right end
            has been pulled more than ``max_end_gap`` out of its gripper.
        max_end_gap: Largest tolerated distance between the right end and its gripper, metres.
        settle_time: Seconds the cell runs with still arms in ``reset`` before the first observation.
        settle_damping: Factor on the cable's damping while it settles in ``reset`` (the physical
            damping is restored before the first observation). The presets' first modes have
            zeta1 = 0.1, so at the physical damping a start would still ring after 1.5 s; ten times
            that damps them near critically and the start is at rest.
        start_chord: Gripper-to-gripper distance at reset as a fraction of the cable length.
        start_chord_max: Upper bound of that distance, metres (keeps long cables inside the workspace).
        start_height: Height of the grippers at reset, metres (raised when the cable would touch the table).
        start_offset_y: Offset of the start configuration along y (towards the front camera: negative).
        max_node_speed: A node faster than this (m/s) means the simulation diverged.
        scene: Geometry and solver settings.
    """

    control_period: float = 0.05
    max_joint_speed: float = math.pi
    joint_limit_margin: float = 0.05
    overextension_ratio: float = D_L_RATIO
    max_end_gap: float = 0.02
    settle_time: float = 1.5
    settle_damping: float = 10.0
    start_chord: float = 0.8
    start_chord_max: float = 0.6
    start_height: float = 0.40
    start_offset_y: float = -0.15
    max_node_speed: float = 50.0
    scene: SceneConfig = field(default_factory=SceneConfig)

    def __post_init__(self) -> None:
        for name in ("control_period", "max_joint_speed", "overextension_ratio", "start_chord", "start_height",
                     "max_node_speed", "start_chord_max", "max_end_gap"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"EnvConfig.{name} must be positive, got {value!r}")
        if self.max_joint_speed > math.pi + 1e-9:
            raise ConfigError(f"EnvConfig.max_joint_speed must be <= pi rad/s (180 deg/s), got {self.max_joint_speed}")
        if not 0 < self.start_chord < 1:
            raise ConfigError(f"EnvConfig.start_chord must be in (0, 1), got {self.start_chord}")
        if self.settle_time < 0 or self.joint_limit_margin < 0:
            raise ConfigError("EnvConfig.settle_time and joint_limit_margin must be >= 0")
        if not (math.isfinite(self.settle_damping) and self.settle_damping >= 1):
            raise ConfigError(f"EnvConfig.settle_damping must be >= 1, got {self.settle_damping!r}")
        fine = self.scene.timestep / self.scene.taut_timestep if self.scene.taut_timestep > 0 else 0.0
        if not (fine >= 1 and abs(fine - round(fine)) < 1e-6):
            raise ConfigError(f"SceneConfig.taut_timestep ({self.scene.taut_timestep}) must divide the physics "
                              f"timestep ({self.scene.timestep})")
        substeps = self.control_period / self.scene.timestep
        if abs(substeps - round(substeps)) > 1e-6:
            raise ConfigError(f"EnvConfig.control_period ({self.control_period}) must be a multiple of the "
                              f"physics timestep ({self.scene.timestep})")


class DualArmCableEnv:
    """A UR5e (left) and an RB5-850E (right) holding the two ends of a cable.

    Args:
        cable: A :class:`CableSpec` or the name of a preset in ``CABLES``.
        seed: Seed of the environment's own random generator (start perturbations).
        config: Episode settings.
    """

    def __init__(self, cable: CableSpec | str = "original", seed: int = 0, config: EnvConfig | None = None):
        if isinstance(cable, str):
            if cable not in CABLES:
                raise ConfigError(f"unknown cable preset {cable!r}; choose one of {', '.join(CABLES)}")
            cable = CABLES[cable]
        if not isinstance(cable, CableSpec):
            raise ConfigError(f"cable must be a CableSpec or a preset name, got {type(cable).__name__}")
        self.cable = cable
        self.config = config or EnvConfig()
        self.model, self.index = build_scene(cable, self.config.scene)
        self.data = mujoco.MjData(self.model)
        self._timestep = float(self.model.opt.timestep)  # SceneConfig.timestep
        self.substeps = round(self.config.control_period / self._timestep)
        self._chunk = max(1, round(0.005 / self.model.opt.timestep))  # steps between taut checks (~5 ms)
        self._seed = seed
        self.rng = np.random.default_rng(seed)
        self._node_weights = _node_weights(cable)
        # the simulator's overextension limit is on the grippers' distance (ratio x L); the real cell,
        # which sees only the nodes, limits the end nodes' span (ratio x L (n - 1) / n, end_span_limit)
        self.grip_distance_limit = self.config.overextension_ratio * cable.length
        self._geom_group = _geom_groups(self.model, self.index)
        lo, hi = self.index.joint_range[:, 0], self.index.joint_range[:, 1]
        self._setpoint_lo = lo + self.config.joint_limit_margin
        self._setpoint_hi = hi - self.config.joint_limit_margin
        self.kinematics = ArmKinematics(self.model, self.index, self._setpoint_lo, self._setpoint_hi, self.data)
        self._time0 = 0.0
        self._last: Observation | None = None

    # ----------------------------------------------------------------------------------------
    @property
    def n_nodes(self) -> int:
        return self.cable.n_nodes

    @property
    def node_weights(self) -> np.ndarray:
        """(N, S + 1) weights that turn ``cable_vertices()`` into the observed nodes (by arc length)."""
        return self._node_weights.copy()

    @property
    def control_period(self) -> float:
        return self.config.control_period

    @property
    def geom_groups(self) -> np.ndarray:
        """(ngeom,) collision group of every geom: 0 table, 1 cable, 2 left arm, 3 right arm, -1 other."""
        return self._geom_group

    @property
    def setpoint_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(12,) lowest and highest joint setpoints a command may reach (limits minus the margin)."""
        return self._setpoint_lo, self._setpoint_hi

    def stop(self) -> None:
        """Zero the commanded joint velocities (the servos hold their setpoints)."""
        self.data.ctrl[:] = 0.0

    @property
    def time(self) -> float:
        return float(self.data.time - self._time0)

    def save_state(self) -> tuple[mujoco.MjData, Observation | None]:
        """A copy of the whole physics state and the last observation, for :meth:`restore_state`
        (a what-if: try a command, observe, then put the cell back exactly as it was)."""
        copy = mujoco.MjData(self.model)
        mujoco.mj_copyData(copy, self.model, self.data)
        return copy, self._last

    def restore_state(self, state: tuple[mujoco.MjData, Observation | None]) -> None:
        """Put the cell back to a :meth:`save_state` of this same cell."""
        mujoco.mj_copyData(self.data, self.model, state[0])
        self._last = state[1]

    @property
    def last_observation(self) -> Observation | None:
        return self._last

    def reset(self, seed: int | None = None, perturb: float = 0.0) -> Observation:
        """Place both grippers on a sagging arc of the cable, let it settle, and observe.

        Args:
            seed: Reseed the environment's generator first (``None`` keeps its stream).
            perturb: 0 gives the nominal start; 1 draws the start chord, height, depth offset and
                a tilt of the cable's plane from their full random ranges.
        """
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        if not 0.0 <= perturb <= 1.0:
            raise ConfigError(f"perturb must be in [0, 1], got {perturb}")
        cfg, cable, m, d, idx = self.config, self.cable, self.model, self.data, self.index
        mujoco.mj_resetData(m, d)
        # A perturbed start the arms cannot reach (long cables near the edge of the workspace) is
        # drawn again with a smaller spread; only an unreachable nominal start is an error.
        attempts = 8 if perturb > 0 else 1
        for attempt in range(attempts):
            scale = perturb * (1 - attempt / attempts)
            q, pitches, err = self._start_pose(self.rng.uniform(-1.0, 1.0, 4) * scale)
            if err <= 1e-3:
                break
        else:
            q, pitches, err = self._start_pose(np.zeros(4))
        if err > 1e-3:
            raise ConfigError(f"start configuration unreachable for cable {cable.name!r} (IK error {err:.3g})")
        d.qpos[idx.arm_qpos] = q
        # Cable joint i turns segment i - 1 into segment i: a rotation about the local y axis.
        turn = np.diff(pitches)
        joint_quats = np.stack([np.cos(turn / 2), np.zeros_like(turn), np.sin(turn / 2), np.zeros_like(turn)], axis=1)
        d.qpos[idx.cable_qpos] = joint_quats.ravel()
        d.act[:] = q
        mujoco.mj_forward(m, d)
        physical = m.dof_damping[idx.cable_dof].copy()
        m.dof_damping[idx.cable_dof] = physical * cfg.settle_damping
        try:
            with mujoco_warnings_kept():  # not into MUJOCO_LOG.TXT in the user's folder
                for _ in range(round(cfg.settle_time / cfg.control_period)):
                    mujoco.mj_step(m, d, nstep=self.substeps)
        finally:
            m.dof_damping[idx.cable_dof] = physical
        self._check_finite()
        self._time0 = float(d.time)
        self._last = self._observe(np.zeros(N_JOINTS), Status())
        return self._last

    def home_joints(self) -> np.ndarray:
        """(12,) joint angles of the nominal start (the home configuration of ``reset(perturb=0)``)."""
        q, _, err = self._start_pose(np.zeros(4))
        if err > 1e-3:
            raise ConfigError(f"start configuration unreachable for cable {self.cable.name!r} (IK error {err:.3g})")
        return q

    def _start_pose(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """Joint angles, segment pitches and IK error of the start pose for perturbation ``r`` (4,)."""
        cfg, cable, m, d, idx = self.config, self.cable, self.model, self.data, self.index
        chord = min(cfg.start_chord * (1 + 0.15 * r[0]), D_L_RATIO) * cable.length
        chord = min(chord, cfg.start_chord_max * (1 + 0.1 * r[0]))
        lengths = np.asarray(cable.segment_lengths)
        pitches = sag_shape(lengths, chord)
        half_chain = cable.segments // 2
        sag = float((lengths[:half_chain] * np.sin(pitches[:half_chain])).sum())
        height = max(cfg.start_height, sag + cable.diameter + 0.15) + 0.08 * r[1]
        centre = np.array([0.0, cfg.start_offset_y + 0.12 * r[2], height])
        yaw = 0.3 * r[3]  # rotate the cable's plane about z
        c, s = math.cos(yaw), math.sin(yaw)
        rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        half = rz @ np.array([chord / 2, 0.0, 0.0])
        targets = ((centre - half, rz @ rot_y(pitches[0])), (centre + half, rz @ rot_y(pitches[-1])))
        q = np.zeros(N_JOINTS)
        worst = 0.0
        for k in range(2):
            sl = slice(6 * k, 6 * k + 6)
            q[sl], err = solve_ik(m, d, idx.grip_sites[k], idx.arm_qpos[sl], idx.arm_dof[sl], idx.joint_range[sl],
                                  targets[k][0], targets[k][1], _IK_SEEDS[k])
            worst = max(worst, err)
        return q, pitches, worst

    def step(self, command: np.ndarray) -> Observation:
        """Apply joint velocities for one control period and observe.

        Args:
            command: (12,) joint velocities in rad/s, left arm's 6 then right arm's 6. Entries beyond
                ``max_joint_speed`` or that would drive a setpoint past a joint limit are clipped;
                the observation's status says so.

        Raises:
            ConfigError: A wrong-shaped or non-finite command.
            SimulationDivergedError: The physics diverged (the status is kept in ``last_observation``).
        """
        if self._last is None:
            raise ConfigError("call reset() before step()")
        u = np.asarray(command, dtype=float)
        if u.shape != (N_JOINTS,):
            raise ConfigError(f"command must have shape (12,), got {u.shape}")
        if not np.isfinite(u).all():
            raise ConfigError("command contains NaN or inf")
        vmax = self.config.max_joint_speed
        speed_clipped = bool((np.abs(u) > vmax + 1e-12).any())
        u = np.clip(u, -vmax, vmax)
        period = self.config.control_period
        setpoint = self.data.act.copy()
        lo = (self._setpoint_lo - setpoint) / period
        hi = (self._setpoint_hi - setpoint) / period
        limited = np.clip(u, np.minimum(lo, 0.0), np.maximum(hi, 0.0))
        limit_clipped = bool((np.abs(limited - u) > 1e-12).any())
        u = limited
        self.data.ctrl[:N_JOINTS] = u  # integrated-position servo
        self.data.ctrl[N_JOINTS:] = u  # its velocity feed-forward
        self._advance()
        new_setpoint = self.data.act
        at_limit = bool(((new_setpoint <= self._setpoint_lo + 1e-6) | (new_setpoint >= self._setpoint_hi - 1e-6)).any())
        diverged = not self._finite()
        status = Status(joint_limit=at_limit, speed_clipped=speed_clipped, limit_clipped=limit_clipped,
                        diverged=diverged, **({} if diverged else self._contacts()))
        if diverged:
            self._last = dataclasses.replace(self._last, status=status)
            raise SimulationDivergedError(f"simulation diverged at t = {self.time:.3f} s (NaN or runaway velocity)")
        obs = self._observe(u, status)
        if float(np.abs(obs.velocities).max()) > self.config.max_node_speed:
            self._last = dataclasses.replace(obs, status=dataclasses.replace(status, diverged=True))
            raise SimulationDivergedError(f"simulation diverged at t = {self.time:.3f} s (a cable node moves faster "
                                          f"than {self.config.max_node_speed} m/s)")
        grips = self.grip_positions()
        if np.linalg.norm(grips[0] - grips[1]) >= self.grip_distance_limit or obs.end_gap > self.config.max_end_gap:
            obs = dataclasses.replace(obs, status=dataclasses.replace(status, overextended=True))
        self._last = obs
        return obs

    def _advance(self) -> None:
        """Run one control period of physics, in chunks of about 5 ms.

        A chunk that starts with a cable joint turning faster than ``scene.taut_joint_speed`` runs
        at ``scene.taut_timestep``. That happens when the arms snap the inextensible chain straight:
        the closed loop nears a kinematic singularity, the joint rates needed to follow the ends
        grow without bound, and the coarse step diverges; ordinary motion never gets there. Once
        the grippers are d_L apart the period ends early: the trial has failed by overextension,
        and the physics past that point is not a cable's.
        """
        m, d, scene = self.model, self.data, self.config.scene
        coarse = self._timestep
        end = float(d.time) + self.config.control_period
        fine_per_coarse = max(1, round(coarse / scene.taut_timestep))
        sites = list(self.index.grip_sites)
        with mujoco_warnings_kept():  # not into MUJOCO_LOG.TXT in the user's folder
            try:
                while float(d.time) < end - 0.5 * coarse:
                    grips = d.site_xpos[sites]
                    if float(np.linalg.norm(grips[1] - grips[0])) >= self.grip_distance_limit:
                        return
                    chunk = min(self._chunk, round((end - float(d.time)) / coarse))
                    if float(np.abs(d.qvel[self.index.cable_dof]).max()) >= scene.taut_joint_speed:
                        m.opt.timestep = coarse / fine_per_coarse
                        mujoco.mj_step(m, d, nstep=chunk * fine_per_coarse)
                        m.opt.timestep = coarse
                    else:
                        mujoco.mj_step(m, d, nstep=chunk)
            finally:
                m.opt.timestep = coarse

    # ----------------------------------------------------------------------------------------
    def cable_vertices(self) -> np.ndarray:
        """(S + 1, 3) segment end points along the cable, left gripper to right."""
        d, idx = self.data, self.index
        return np.vstack([d.xpos[idx.cable_bodies], d.site_xpos[idx.tip_site][None]])

    def _vertex_velocities(self) -> np.ndarray:
        d, idx = self.data, self.index
        bodies = np.append(idx.cable_bodies, idx.cable_bodies[-1])
        points = self.cable_vertices()
        ref = d.subtree_com[self.model.body_rootid[bodies]]
        cvel = d.cvel[bodies]
        return cvel[:, 3:] + np.cross(cvel[:, :3], points - ref)

    def twist_to_command(self, twists: np.ndarray, damping: float = 1e-4, limit_zone: float = 0.0) -> np.ndarray:
        """Joint velocities (12,) that move the two grippers with the given twists (resolved rate;
        :meth:`ArmKinematics.twist_to_command <dloshape.sim.kinematics.ArmKinematics.twist_to_command>`,
        with the setpoint limits as the joints' bounds)."""
        return self.kinematics.twist_to_command(twists, damping=damping, limit_zone=limit_zone)

    def joint_positions(self) -> np.ndarray:
        return self.data.qpos[self.index.arm_qpos].copy()

    def grip_positions(self) -> np.ndarray:
        """(2, 3) positions of the left and right gripper points (where the cable ends are held)."""
        return self.data.site_xpos[list(self.index.grip_sites)].copy()

    def grip_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """The gripper points (2, 3) and their orientations (2, 3, 3, columns: the gripper's axes in the
        world frame), left then right."""
        return self.kinematics.grip_frames()

    def grip_positions_at(self, joints: np.ndarray) -> np.ndarray:
        """(T, 2, 3) gripper points of the arms at (T, 12) joint angles (forward kinematics on a scratch
        copy of the state: the cell itself does not move)."""
        joints = np.asarray(joints, dtype=float).reshape(-1, N_JOINTS)
        data = mujoco.MjData(self.model)
        sites = list(self.index.grip_sites)
        out = np.empty((len(joints), 2, 3))
        for t, q in enumerate(joints):
            data.qpos[self.index.arm_qpos] = q
            mujoco.mj_kinematics(self.model, data)
            out[t] = data.site_xpos[sites]
        return out

    def _observe(self, command: np.ndarray, status: Status) -> Observation:
        d, idx = self.data, self.index
        w = self._node_weights
        positions = w @ self.cable_vertices()
        velocities = w @ self._vertex_velocities()
        gap = float(np.linalg.norm(d.site_xpos[idx.tip_site] - d.site_xpos[idx.grip_sites[1]]))
        return Observation(positions=positions, velocities=velocities, joint_positions=d.qpos[idx.arm_qpos].copy(),
                           joint_velocities=d.qvel[idx.arm_dof].copy(), command=np.array(command, dtype=float),
                           time=self.time, status=status, end_gap=gap)

    def _contacts(self) -> dict[str, bool]:
        ncon = self.data.ncon
        if ncon == 0:
            return {"table_contact": False, "arm_contact": False}
        groups = self._geom_group[self.data.contact.geom[:ncon]]  # (ncon, 2): 0 table 1 cable 2/3 arms
        g_min, g_max = groups.min(axis=1), groups.max(axis=1)
        table = bool(((g_min == 0) & (g_max >= 2)).any())
        arms = bool(((g_min == 2) & (g_max == 3)).any())
        return {"table_contact": table, "arm_contact": arms}

    def _finite(self) -> bool:
        d = self.data
        # MuJoCo resets the state by itself after a bad acceleration and only counts a warning;
        # that count must be read, or a blown-up episode would silently restart from qpos0.
        bad = d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0
        return bool(not bad and np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()
                    and np.abs(d.qvel).max() < 1e4)

    def _check_finite(self) -> None:
        if not self._finite():
            raise SimulationDivergedError(f"simulation diverged while settling cable {self.cable.name!r}")


def _node_weights(cable: CableSpec) -> np.ndarray:
    """(N, S + 1) linear weights that turn segment end points into node positions (by arc length)."""
    n, s = cable.n_nodes, cable.segments
    ends = np.asarray(cable.segment_ends)
    arc = (np.arange(n) + 0.5) * cable.length / n
    k = np.clip(np.searchsorted(ends, arc, side="right") - 1, 0, s - 1)
    frac = (arc - ends[k]) / (ends[k + 1] - ends[k])
    w = np.zeros((n, s + 1))
    w[np.arange(n), k] = 1 - frac
    w[np.arange(n), k + 1] += frac
    return w


def _geom_groups(model: mujoco.MjModel, index: CellIndex) -> np.ndarray:
    groups = np.full(model.ngeom, -1, dtype=int)
    groups[index.table_geom] = 0
    groups[index.cable_geoms] = 1
    groups[index.arm_geoms[0]] = 2
    groups[index.arm_geoms[1]] = 3
    return groups
