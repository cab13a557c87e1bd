"""Assembling the real cell from a JSON file: robots, cameras, calibration, safety settings.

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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from dloshape.errors import ConfigError, DataError
from dloshape.perception.camera import StereoRig
from dloshape.perception.stereo import StereoPerception
from dloshape.robots.cameras import CameraPair, OpenCVCameraPair, camera_spec, open_camera_pair
from dloshape.robots.cell import RealCell
from dloshape.robots.drivers import ArmDriver, RB5Driver, URDriver
from dloshape.robots.safety import SafeArm, SafetyConfig
from dloshape.sim.cable import CableSpec
from dloshape.sim.scene import build_scene

__all__ = ["CameraPair", "OpenCVCameraPair", "RealCellConfig", "build_real_cell", "load_real_config"]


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


class _LeftGripper:
    """Forward kinematics of the left gripper point from measured joint angles (the cell's model)."""

    def __init__(self, cable: CableSpec):
        self.model, self.index = build_scene(cable)
        self.data = mujoco.MjData(self.model)

    def __call__(self, q: np.ndarray) -> np.ndarray:
        self.data.qpos[self.index.arm_qpos] = q
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.site_xpos[self.index.grip_sites[0]].copy()


def build_real_cell(config: RealCellConfig, cable: CableSpec, cameras: CameraPair | None = None,
                    drivers: tuple[ArmDriver, ArmDriver] | None = None, **cell_kw: Any) -> RealCell:
    """The real cell: safe UR5e and RB5 arms, the camera pair and stereo perception of n markers.

    ``cameras`` and ``drivers`` default to the configured hardware; tests pass simulated ones.
    """
    rig = StereoRig.load(config.calibration)
    perception = StereoPerception(rig, cable.n_nodes, spacing=cable.length / cable.n_nodes)
    left_driver, right_driver = drivers or (URDriver(config.ur_host), RB5Driver(config.rb5_host))
    camera_pair = cameras or open_camera_pair(config.cameras)
    model, index = build_scene(cable)
    ranges = model.jnt_range[[model.dof_jntid[d] for d in index.arm_dof]]
    left = SafeArm(left_driver, ranges[:6], config.safety, "ur5e")
    right = SafeArm(right_driver, ranges[6:], config.safety, "rb5")
    gripper = _LeftGripper(cable)

    def nodes() -> np.ndarray | None:
        first, second = camera_pair.grab()
        q = np.concatenate([left.joint_positions(), right.joint_positions()])
        return perception(first, second, gripper(q)).nodes

    return RealCell(left, right, nodes, cable, control_period=config.control_period, **cell_kw)
