"""The real cell: two safe arms and stereo-perceived cable nodes behind the ``Cell`` interface.

``RealCell``: each ``step`` sends both arms their 6 joint velocities through the safety layer, waits
for the end of the control period (the paper's real loop: 5 Hz), and observes the nodes from the
node source (stereo perception in the real system) and the joint angles from the drivers. What the
simulator can see but a real cell cannot (table contact, arm-arm contact) is left to the robots' own
protective stops, which surface as driver errors and stop both arms. Overextension is flagged when
the end nodes are further apart than d_L.

``build_real_cell`` assembles it from a JSON file: robots, cameras, calibration, safety settings.
Example ``real_cell.json``::

    {"ur_host": "192.168.0.10", "rb5_host": "192.168.0.20", "calibration": "stereo.json",
     "cameras": [0, 1], "control_period": 0.2,
     "safety": {"max_speed": 0.3, "watchdog_timeout": 0.5, "command_duration": 0.2}}

``cameras`` are two OpenCV capture indices or URLs (USB or GigE cameras with an OpenCV backend),
or Basler cameras through the pylon SDK: ``{"type": "basler", "serials": ["40012345", "40012346"],
"exposure_us": 5000}`` (see :mod:`dloshape.robots.cameras`). Any other camera pair plugs in as an
object with ``grab()`` returning two RGB images.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dloshape.cable_spec import CableSpec
from dloshape.core import D_L_RATIO, N_JOINTS, Observation, Status, end_node_span, split_arms
from dloshape.errors import ConfigError, DataError
from dloshape.perception.camera import StereoRig
from dloshape.perception.stereo import StereoPerception
from dloshape.robots.cameras import CameraPair, OpenCVCameraPair, camera_spec, open_camera_pair
from dloshape.robots.drivers import ArmDriver, RB5Driver, URDriver
from dloshape.robots.safety import SafeArm, SafetyConfig, SafetyStop
from dloshape.sim.kinematics import ArmKinematics
from dloshape.sim.scene import build_scene

__all__ = ["CameraPair", "NodeSource", "OpenCVCameraPair", "RealCell", "RealCellConfig", "build_real_cell",
           "load_real_config"]


# Returns the cable's (n, 3) nodes in the robot frame, or None when they cannot be seen.
NodeSource = Callable[[], "np.ndarray | None"]


class RealCell:
    """Args:
        left, right: The safe UR5e and RB5 arms.
        nodes: The node source.
        cable: The cable's spec (its n and length).
        control_period: Seconds per step (0.2 s in the paper's real system).
        overextension_ratio: d_L as a fraction of the largest node span.
        wait: Called with the seconds left in the period (``time.sleep`` by default; the simulated
            harness advances the simulator instead).
        clock: Seconds, for the periods and the observations' times (``time.monotonic``; the dry
            run passes the simulator's clock).
        owned: What :meth:`close` closes besides the arms (the camera pair the cell opened itself).
        kinematics: The arms' kinematics on the cell's model (:class:`~dloshape.sim.kinematics.ArmKinematics`,
            on a scratch state), for the controllers that servo the grippers (``--method ends``):
            :meth:`grip_frames` and :meth:`twist_to_command` read them at the last observation's
            measured joints. ``None``: the cell offers none (those controllers refuse it).
    """

    def __init__(self, left: SafeArm, right: SafeArm, nodes: NodeSource, cable: CableSpec, control_period: float = 0.2,
                 overextension_ratio: float = D_L_RATIO, wait: Callable[[float], None] = time.sleep,
                 clock: Callable[[], float] = time.monotonic, owned: tuple[Callable[[], None], ...] = (),
                 kinematics: ArmKinematics | None = None):
        self.left, self.right = left, right
        self.kinematics = kinematics
        self._owned = owned
        self.nodes = nodes
        self.cable = cable
        self._period = control_period
        self.end_span_limit = overextension_ratio * end_node_span(cable)
        self._wait = wait
        self._clock = clock
        self._t0 = clock()
        self._deadline = self._t0
        self._last: Observation | None = None

    @property
    def n_nodes(self) -> int:
        return self.cable.n_nodes

    @property
    def control_period(self) -> float:
        return self._period

    @property
    def last_observation(self) -> Observation | None:
        return self._last

    def observe(self, command: np.ndarray | None = None, clipped: bool = False) -> Observation:
        nodes = self.nodes()
        q = np.concatenate([self.left.joint_positions(), self.right.joint_positions()])
        previous = self._last
        lost = nodes is None
        if nodes is None:
            positions = previous.positions if previous is not None else np.full((self.n_nodes, 3), np.nan)
        else:
            positions = np.asarray(nodes, dtype=float)
        velocities = (np.zeros_like(positions) if lost or previous is None
                      else (positions - previous.positions) / self._period)
        overextended = bool(not lost and np.linalg.norm(positions[0] - positions[-1]) >= self.end_span_limit)
        status = Status(perception_lost=lost, overextended=overextended, speed_clipped=clipped)
        qd = np.zeros(N_JOINTS) if previous is None else (q - previous.joint_positions) / self._period
        self._last = Observation(positions=positions, velocities=velocities, joint_positions=q, joint_velocities=qd,
                                 command=np.zeros(N_JOINTS) if command is None else command,
                                 time=self._clock() - self._t0, status=status, end_gap=0.0)
        return self._last

    def _arms_at_last_observation(self) -> ArmKinematics:
        if self.kinematics is None:
            raise ConfigError("this real cell was built without the arms' kinematics (RealCell(kinematics=...), as "
                              "build_real_cell gives it): use --method mpc")
        last = self._last if self._last is not None else self.observe()
        self.kinematics.set_joints(last.joint_positions)
        return self.kinematics

    def grip_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """The gripper points (2, 3) and orientations (2, 3, 3) at the last observation's measured joints."""
        return self._arms_at_last_observation().grip_frames()

    def twist_to_command(self, twists: np.ndarray, *, limit_zone: float = 0.0) -> np.ndarray:
        """Joint velocities (12,) that move the grippers with ``twists`` (2, 6), from the last
        observation's measured joints (resolved rate; the safety layer's limits less its margin
        are the joints' bounds)."""
        return self._arms_at_last_observation().twist_to_command(twists, limit_zone=limit_zone)

    def step(self, command: np.ndarray) -> Observation:
        try:
            u = np.asarray(command, dtype=float)
            if u.shape != (N_JOINTS,):  # any shape, refused here as SafeArm refuses it: both arms stop
                raise SafetyStop(f"refused command of shape {u.shape} (need {N_JOINTS} joint velocities); arms stopped")
            left_u, right_u = split_arms(u)
            sent = np.concatenate([self.left.command(left_u), self.right.command(right_u)])
        except (SafetyStop, TypeError, ValueError) as exc:
            self.stop()
            if isinstance(exc, SafetyStop):
                raise
            raise SafetyStop(f"refused command {command!r} ({exc}); arms stopped") from None
        self._deadline = max(self._deadline + self._period, self._clock())
        self._wait(max(0.0, self._deadline - self._clock()))
        return self.observe(sent, clipped=bool(self.left.last_clipped or self.right.last_clipped))

    def stop(self) -> None:
        self.left.stop()
        self.right.stop()

    def close(self) -> None:
        """Stop both arms, close their connections and what the cell opened itself (its cameras)."""
        try:
            self.stop()
        finally:
            for close in (self.left.close, self.right.close, *self._owned):
                close()


@dataclass(frozen=True)
class RealCellConfig:
    ur_host: str
    rb5_host: str
    calibration: str
    cameras: Any = (0, 1)  # two OpenCV devices, or a {"type": "basler", ...} entry
    control_period: float = 0.2
    safety: SafetyConfig = field(default_factory=SafetyConfig)


_KEYS = ("ur_host", "rb5_host", "calibration", "cameras", "control_period", "safety")


def load_real_config(path: str | Path) -> RealCellConfig:
    """Read ``real_cell.json`` and check it: every key known, every value of its kind (the calibration
    file itself is read by :func:`build_real_cell`).

    Raises:
        DataError: The file is missing or not a JSON object.
        ConfigError: An unknown or missing key, or a value of the wrong kind, named with the file.
    """
    path = Path(path)
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: not a readable JSON file ({exc})") from None
    if not isinstance(d, dict):
        raise DataError(f"{path}: not a real-cell file (a JSON {type(d).__name__}, not an object)")
    unknown = sorted(set(d) - set(_KEYS))
    if unknown:
        raise ConfigError(f"{path}: unknown key(s) {', '.join(map(repr, unknown))}; known: {', '.join(_KEYS)}")
    missing = {"ur_host", "rb5_host", "calibration"} - set(d)
    if missing:
        raise ConfigError(f"{path}: missing {', '.join(sorted(missing))}")
    for key in ("ur_host", "rb5_host", "calibration"):
        if not isinstance(d[key], str) or not d[key]:
            raise ConfigError(f"{path}: {key} must be a non-empty string, got {d[key]!r}")
    calibration = Path(d["calibration"])
    if not calibration.is_absolute():
        calibration = path.parent / calibration
    control_period = _number(d.get("control_period", 0.2), "control_period", path)
    if not 0 < control_period <= 10:
        raise ConfigError(f"{path}: control_period must be in (0, 10] s, got {control_period}")
    return RealCellConfig(ur_host=d["ur_host"], rb5_host=d["rb5_host"], calibration=str(calibration),
                          cameras=_cameras(d.get("cameras", [0, 1]), path), control_period=control_period,
                          safety=_safety(d.get("safety", {}), path))


def _number(value: Any, key: str, path: Path) -> float:
    import math

    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{path}: {key} must be a finite number, got {value!r}")
    return float(value)


def _safety(entry: Any, path: Path) -> SafetyConfig:
    import dataclasses

    if not isinstance(entry, dict):
        raise ConfigError(f"{path}: safety must be an object of settings, got {entry!r}")
    known = [f.name for f in dataclasses.fields(SafetyConfig)]
    unknown = sorted(set(entry) - set(known))
    if unknown:
        raise ConfigError(f"{path}: unknown safety setting(s) {', '.join(map(repr, unknown))}; known: "
                          f"{', '.join(known)}")
    values = {key: _number(value, f"safety.{key}", path) for key, value in entry.items()}
    try:
        return SafetyConfig(**values)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def _cameras(spec: Any, path: Path) -> Any:
    try:
        return camera_spec(spec)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def build_real_cell(config: RealCellConfig, cable: CableSpec, cameras: CameraPair | None = None,
                    drivers: tuple[ArmDriver, ArmDriver] | None = None, rig: StereoRig | None = None,
                    **cell_kw: Any) -> RealCell:
    """The real cell: safe UR5e and RB5 arms, the camera pair and stereo perception of n markers.

    ``cameras``, ``drivers`` and ``rig`` default to the configured hardware and calibration file;
    the dry run (:mod:`dloshape.cells.standin`) and the tests pass simulated ones.
    """
    rig = rig or StereoRig.load(config.calibration)
    perception = StereoPerception(rig, cable.n_nodes, spacing=cable.length / cable.n_nodes)
    # The UR's robot-side watchdog stops it after two control periods without a command.
    left_driver, right_driver = drivers or (URDriver(config.ur_host, watchdog_hz=1 / (2 * config.control_period)),
                                            RB5Driver(config.rb5_host))
    camera_pair = cameras or open_camera_pair(config.cameras)
    if cameras is None:  # opened here: the cell closes them
        cell_kw = {**cell_kw, "owned": (*cell_kw.get("owned", ()), camera_pair.close)}
    model, index = build_scene(cable)
    ranges = model.jnt_range[[model.dof_jntid[d] for d in index.arm_dof]]
    left = SafeArm(left_driver, ranges[:6], config.safety, "ur5e")
    right = SafeArm(right_driver, ranges[6:], config.safety, "rb5")
    margin = config.safety.limit_margin  # SafeArm lets a joint this close to a limit move only away from it
    kinematics = ArmKinematics(model, index, ranges[:, 0] + margin, ranges[:, 1] - margin)

    def nodes() -> np.ndarray | None:
        first, second = camera_pair.grab()
        kinematics.set_joints(np.concatenate([left.joint_positions(), right.joint_positions()]))
        return perception(first, second, kinematics.grip_frames()[0][0]).nodes  # the left gripper's point

    return RealCell(left, right, nodes, cable, control_period=config.control_period,
                    **{"kinematics": kinematics, **cell_kw})
