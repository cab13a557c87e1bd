"""Assemble the cell — table, UR5e (left), RB5-850E (right), grippers, cable, cameras — into one
MuJoCo model, and look up every id the environment needs once (:class:`CellIndex`).

World frame: table top is the plane z = 0, x points from the left arm (UR5e, base at x = -0.65)
to the right arm (RB5-850E, base at x = +0.65), z up. Collision classes (contype / conaffinity):
table 1/0, cable 2/1, left arm 4/9, right arm 8/5, so the table touches everything, the arms touch
each other, and nothing touches itself or the cable (the cable is fatter than its segments are
long, so cable self-contact would be permanent).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from dloshape.errors import ConfigError
from dloshape.sim.cable import CableSpec
from dloshape.sim.robots import RB5_850E, UR5E, ArmSpec, arm_xml

__all__ = ["ARMS", "PHYSICS_VERSION", "STEREO_CAMERAS", "CellIndex", "SceneConfig", "build_scene"]

# Raised whenever the simulated physics changes in code (not only in config values), so that stored
# datasets and campaign journals made on other physics are never resumed into. What each version
# changed: CHANGELOG.md, "Physics versions".
PHYSICS_VERSION = 4

ARMS: tuple[tuple[str, ArmSpec], ...] = (("left", UR5E), ("right", RB5_850E))
STEREO_CAMERAS = ("stereo_upper", "stereo_lower")
STEREO_FOVY = 42.0


@dataclass(frozen=True)
class SceneConfig:
    """Geometry and solver settings of the cell.

    Attributes:
        base_separation: Distance between the two arm bases along x, metres.
        gripper_length: Flange-to-cable-end distance of the simple grippers, metres.
        timestep: Physics step, seconds.
        weld_timeconst: Time constant of the weld that holds the cable's right end, seconds (>= 2 dt).
        weld_solimp: The weld's impedance (MuJoCo ``solimp``). A cable segment weighs grams, so the
            constraint's regularisation (proportional to 1 - d) would let the bending moment turn
            the held end tens of degrees out of its gripper at MuJoCo's default d = 0.9-0.95; even a
            fraction of a degree moves the stubby ``shorter`` cable's f1 (docs/simulator.md, "Cable").
        taut_timestep: Physics step used while a cable joint turns faster than ``taut_joint_speed``
            (a cable snapped straight; see ``DualArmCableEnv``), seconds.
        taut_joint_speed: That joint speed, rad/s. Ordinary motion stays far below it.
        servo_kp: Position gain of the (shoulder/elbow, wrist) joint servos, N*m/rad. The arms are
            stiff position-controlled robots: their harmonic-drive joints alone are of order 1e4 to
            1e5 N*m/rad (the catalogue's torsional stiffness K3 for the gear sizes of 5 kg cobots).
            At 80000 / 16000, 1 N at a gripper moves it 5 um and 0.1 N*m turns it 7.5 urad. Softer
            servos (MuJoCo Menagerie's 5000 / 1000) let a swinging hose move the grippers, and their
            springs take part of its first mode (docs/simulator.md, "Arms").
        servo_kv: Damping gain of the servos, N*m*s/rad (Menagerie's servos' damping ratio: kv
            scaled with sqrt(kp)).
        cable_armature: Rotor inertia added to each cable joint, kg*m^2; ``None``: ``4 k dt^2`` with
            k the stiffest joint's stiffness, the least that keeps the chain's highest (zig-zag) mode,
            omega^2 ~ 4 k / I, within omega * dt <= 1 under the explicit spring. It weighs mostly on
            those mesh-scale modes: halving it changes f1 by under 5 % for every preset
            (tests/sim/test_modal.py measures it).
        integrator: MuJoCo integrator.
        markers: Number of coloured marker balls on the cable for the stereo cameras (0: none); ball
            j is centred at arc length (j + 0.5) * length / markers, i.e. on node j of an n = markers cable.
        marker_rgba: Colour of the markers.
        marker_margin: Marker balls are this much larger in radius than the cable, metres, so their
            silhouette (a disc around the projected centre) is not cut by the cable itself.
    """

    base_separation: float = 1.3
    gripper_length: float = 0.07
    timestep: float = 0.001
    weld_timeconst: float = 0.002
    weld_solimp: tuple[float, float, float] = (0.9999, 0.9999, 0.001)
    taut_timestep: float = 0.00025
    taut_joint_speed: float = 40.0
    servo_kp: tuple[float, float] = (80000.0, 16000.0)
    servo_kv: tuple[float, float] = (800.0, 80.0)
    cable_armature: float | None = None
    integrator: str = "implicitfast"
    markers: int = 0
    marker_rgba: tuple[float, float, float, float] = (0.1, 0.85, 0.1, 1.0)
    marker_margin: float = 0.012

    def armature_for(self, cable: CableSpec) -> float:
        """The rotor inertia each cable joint gets, kg*m^2 (see ``cable_armature``)."""
        if self.cable_armature is not None:
            return self.cable_armature
        return 4 * max(cable.joint_stiffnesses) * self.timestep**2


def _lookat(eye: tuple[float, float, float], target: tuple[float, float, float]) -> str:
    e, t = np.asarray(eye), np.asarray(target)
    z = e - t
    z /= np.linalg.norm(z)
    x = np.cross((0.0, 0.0, 1.0), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return " ".join(f"{v:.5f}" for v in (*x, *y))


def _cable_xml(cable: CableSpec, armature: float, markers: int = 0,
               marker_rgba: tuple[float, float, float, float] = (0.1, 0.85, 0.1, 1.0),
               marker_margin: float = 0.012) -> str:
    lengths = cable.segment_lengths
    ends = np.asarray(cable.segment_ends)
    # Marker j at arc length (j + 0.5) L / markers: in segment k at offset s - ends[k] along its x axis.
    marks: dict[int, list[float]] = {}
    for j in range(markers):
        arc = (j + 0.5) * cable.length / markers
        k = int(np.clip(np.searchsorted(ends, arc, side="right") - 1, 0, cable.segments - 1))
        marks.setdefault(k, []).append(arc - float(ends[k]))
    rgba = " ".join(f"{c:g}" for c in marker_rgba)
    radius = cable.diameter / 2
    stiffness, damping = cable.joint_stiffnesses, cable.joint_dampings
    parts = []
    for i, seg in enumerate(lengths):
        pos = "0 0 0" if i == 0 else f"{lengths[i - 1]:.6g} 0 0"
        parts.append(f'<body name="cable/B{i}" pos="{pos}">')
        if i > 0:
            parts.append(f'<joint name="cable/J{i}" type="ball" stiffness="{stiffness[i - 1]:.6g}" '
                         f'damping="{damping[i - 1]:.6g}" armature="{armature:.6g}"/>')
        parts.append(f'<geom name="cable/G{i}" class="cable" size="{radius:.6g}" '
                     f'fromto="0 0 0 {seg:.6g} 0 0" mass="{cable.mass * seg / cable.length:.6g}"/>')
        for off in marks.get(i, []):
            parts.append(f'<geom class="marker" size="{radius + marker_margin:.6g}" pos="{off:.6g} 0 0" '
                         f'rgba="{rgba}"/>')
        if i == cable.segments - 1:
            parts.append(f'<site name="cable/tip" pos="{seg:.6g} 0 0" size="0.004"/>')
    parts.extend(["</body>"] * cable.segments)
    return "\n".join(parts)


def _gripper_xml(prefix: str, length: float, inner: str) -> str:
    # Flange frame: +z is the outward normal. The gripper is a capsule along +z; the cable end sits
    # at its tip. Left: cable body frame x along +z. Right: weld site frame x along -z (into it).
    h = math.sqrt(0.5)
    site_quat = f"{h} 0 {h} 0" if prefix == "right" else f"{h} 0 {-h} 0"
    return (f'<geom name="{prefix}/gripper_geom" class="{prefix}_arm" type="capsule" size="0.03" '
            f'fromto="0 0 0.01 0 0 {length - 0.035:.6g}"/>'
            f'<body name="{prefix}/grip" pos="0 0 {length:.6g}" quat="{site_quat}">'
            f'<site name="{prefix}/grip_site" size="0.006" rgba="1 0.6 0 1"/>{inner}</body>')


def build_xml(cable: CableSpec, config: SceneConfig | None = None) -> str:
    """The cell's MJCF text."""
    cfg = config or SceneConfig()
    half = cfg.base_separation / 2
    kp_big, kp_small = cfg.servo_kp
    kv_big, kv_small = cfg.servo_kv
    left = arm_xml(UR5E, "left", (-half, 0, 0), (1, 0, 0, 0),
                   _gripper_xml("left", cfg.gripper_length,
                                _cable_xml(cable, cfg.armature_for(cable), cfg.markers, cfg.marker_rgba,
                                           cfg.marker_margin)), "left_arm")
    right = arm_xml(RB5_850E, "right", (half, 0, 0), (0, 0, 0, 1),
                    _gripper_xml("right", cfg.gripper_length, ""), "right_arm")
    # Joint servo = PD on the integrated command with velocity feed-forward:
    #   tau = kp * (q_ref - q) + kv * (u - qdot),  q_ref = integral of u.
    # MuJoCo has no single actuator for that, so each joint gets an intvelocity (the kp part, whose
    # activation is q_ref) and a velocity actuator (the kv part); both receive the same command u.
    actuators = []
    feedforward = []
    excludes = []
    for prefix, arm in ARMS:
        excludes.append(f'<exclude body1="table" body2="{prefix}/{arm.links[0].name}"/>')
        for link in arm.links:
            big = link.big
            kp, kv = (kp_big, kv_big) if big else (kp_small, kv_small)
            torque = arm.torque_big if big else arm.torque_small
            actuators.append(
                f'<intvelocity name="{prefix}/{link.joint}" joint="{prefix}/{link.joint}" kp="{kp:g}" '
                f'ctrlrange="{-arm.max_speed:.6g} {arm.max_speed:.6g}" forcerange="{-torque:g} {torque:g}" '
                f'actrange="{link.range[0]:.6g} {link.range[1]:.6g}"/>')
            feedforward.append(
                f'<velocity name="{prefix}/{link.joint}_ff" joint="{prefix}/{link.joint}" kv="{kv:g}" '
                f'ctrlrange="{-arm.max_speed:.6g} {arm.max_speed:.6g}" forcerange="{-torque:g} {torque:g}"/>')
    cameras = "\n".join([
        f'<camera name="front" pos="0 -1.45 0.7" xyaxes="{_lookat((0, -1.45, 0.7), (0, -0.1, 0.3))}" fovy="45"/>',
        f'<camera name="side" pos="1.6 -1.2 0.9" xyaxes="{_lookat((1.6, -1.2, 0.9), (0, 0, 0.3))}" fovy="50"/>',
        f'<camera name="top" pos="0 -0.3 2.0" xyaxes="{_lookat((0, -0.3, 2.0), (0, 0, 0.2))}" fovy="50"/>',
        # The stereo pair (like the paper's two Basler cameras in front of the cell), one above the
        # other so that epipolar lines cross the mostly horizontal cable instead of running along it.
        *(f'<camera name="{name}" pos="{x:g} -1.1 {z:g}" xyaxes="{_lookat((x, -1.1, z), (0, -0.15, 0.3))}" '
          f'fovy="{STEREO_FOVY:g}"/>' for name, x, z in (("stereo_upper", 0.05, 1.0), ("stereo_lower", -0.05, 0.55))),
    ])
    return f"""<mujoco model="dloshape_cell">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{cfg.timestep:g}" integrator="{cfg.integrator}"/>
  <visual><global offwidth="1280" offheight="960"/><quality shadowsize="2048"/></visual>
  <default>
    <joint damping="0"/>
    <default class="joint_big"><joint armature="0.1" damping="1"/></default>
    <default class="joint_small"><joint armature="0.1" damping="0.5"/></default>
    <default class="left_arm"><geom contype="4" conaffinity="9" rgba="0.55 0.65 0.8 1" density="0"/></default>
    <default class="right_arm"><geom contype="8" conaffinity="5" rgba="0.85 0.85 0.85 1" density="0"/></default>
    <default class="cable"><geom type="capsule" contype="2" conaffinity="1" rgba="0.15 0.15 0.15 1"
      friction="0.6 0.005 0.0001"/></default>
    <default class="marker"><geom type="sphere" contype="0" conaffinity="0" mass="0" group="1"/></default>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.78 0.7" rgb2="0.75 0.71 0.63" width="256"
      height="256"/>
    <material name="table" texture="grid" texrepeat="6 4"/>
  </asset>
  <worldbody>
    <light pos="0 -0.5 2.5" dir="0 0.2 -1" diffuse="0.8 0.8 0.8"/>
    <light pos="0 1 2" dir="0 -0.3 -1" diffuse="0.3 0.3 0.3" castshadow="false"/>
    <body name="table">
      <geom name="table" type="box" size="1.0 0.7 0.025" pos="0 0 -0.025" contype="1" conaffinity="0"
        material="table"/>
    </body>
    {cameras}
    {left}
    {right}
  </worldbody>
  <contact>{''.join(excludes)}</contact>
  <equality>
    <weld name="right_hold" site1="cable/tip" site2="right/grip_site" solref="{cfg.weld_timeconst:g} 1"
      solimp="{' '.join(f'{v:g}' for v in cfg.weld_solimp)}"/>
  </equality>
  <actuator>
    {chr(10).join(actuators + feedforward)}
  </actuator>
</mujoco>"""


@dataclass(frozen=True)
class CellIndex:
    """Ids and addresses looked up once in a built model."""

    arm_qpos: np.ndarray  # (12,) qpos addresses, left arm's 6 then right arm's 6
    arm_dof: np.ndarray  # (12,) dof addresses
    joint_range: np.ndarray  # (12, 2)
    cable_bodies: np.ndarray  # (S,) body ids of the segments
    cable_qpos: np.ndarray  # qpos addresses of the cable's ball joints
    cable_dof: np.ndarray
    tip_site: int
    grip_sites: tuple[int, int]
    flange_sites: tuple[int, int]
    table_geom: int
    arm_geoms: tuple[np.ndarray, np.ndarray]  # geom ids of the left and the right arm (incl. gripper)
    cable_geoms: np.ndarray
    root_body: int  # root of the kinematic tree that holds the cable (left/mount)


def build_scene(cable: CableSpec, config: SceneConfig | None = None) -> tuple[mujoco.MjModel, CellIndex]:
    """Compile the cell for ``cable`` and return the model with its :class:`CellIndex`.

    Raises:
        ConfigError: A cable MuJoCo cannot simulate (segments too short or too light for its
            numerical limits), naming the cable's size and MuJoCo's reason.
    """
    try:
        model = mujoco.MjModel.from_xml_string(build_xml(cable, config))
    except ValueError as exc:  # MuJoCo's compiler: "Error: ...\nElement name 'cable/B1', ..."
        reason = "; ".join(line.strip().removeprefix("Error: ") for line in str(exc).splitlines()[:2] if line.strip())
        raise ConfigError(f"the cable {cable.name!r} (length {cable.length:g} m, diameter {cable.diameter:g} m, mass "
                          f"{cable.mass:g} kg, {cable.segments} segments) cannot be simulated: {reason}; give it "
                          "a larger size or mass") from None

    def jid(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)

    def sid(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)

    arm_joints = [jid(f"{prefix}/{j}") for prefix, arm in ARMS for j in arm.joint_names]
    cable_joints = [jid(f"cable/J{i}") for i in range(1, cable.segments)]
    bodies = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"cable/B{i}")
                       for i in range(cable.segments)])
    geom_body = model.geom_bodyid
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or "" for b in geom_body]
    arm_geoms = tuple(np.array([g for g in range(model.ngeom) if names[g].startswith(prefix + "/")])
                      for prefix in ("left", "right"))
    cable_qpos = np.concatenate([np.arange(model.jnt_qposadr[j], model.jnt_qposadr[j] + 4) for j in cable_joints])
    cable_dof = np.concatenate([np.arange(model.jnt_dofadr[j], model.jnt_dofadr[j] + 3) for j in cable_joints])
    index = CellIndex(
        arm_qpos=model.jnt_qposadr[arm_joints].copy(),
        arm_dof=model.jnt_dofadr[arm_joints].copy(),
        joint_range=model.jnt_range[arm_joints].copy(),
        cable_bodies=bodies,
        cable_qpos=cable_qpos,
        cable_dof=cable_dof,
        tip_site=sid("cable/tip"),
        grip_sites=(sid("left/grip_site"), sid("right/grip_site")),
        flange_sites=(sid("left/flange_site"), sid("right/flange_site")),
        table_geom=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "table"),
        arm_geoms=(arm_geoms[0], arm_geoms[1]),
        cable_geoms=np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"cable/G{i}")
                              for i in range(cable.segments)]),
        root_body=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "left/mount"),
    )
    return model, index
