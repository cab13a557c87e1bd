"""Stand-ins for the real cell's hardware: the simulated arms as :class:`ArmDriver` s and the simulated
stereo cameras as a camera pair, so the safety layer and ``RealCell`` run against the simulator exactly
as they would against the hardware. ``dloshape collect --real CONFIG --dry-run`` and the tests use them.
"""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING

import numpy as np

from dloshape.core import N_JOINTS, Observation
from dloshape.sim.env import DualArmCableEnv

if TYPE_CHECKING:
    from dloshape.cable_spec import CableSpec
    from dloshape.cells.real import RealCell, RealCellConfig

__all__ = ["SimArmDriver", "SimArms", "SimCameras", "dry_run_cell"]


class SimArms:
    """Holds the pending command of both simulated arms; ``tick()`` advances the cell one period."""

    def __init__(self, env: DualArmCableEnv):
        self.env = env
        self.pending = np.zeros(N_JOINTS)
        self.stops = [0, 0]
        self.lock = threading.Lock()

    def driver(self, side: str) -> SimArmDriver:
        return SimArmDriver(self, 0 if side == "left" else 1)

    def tick(self) -> Observation:
        with self.lock:
            command = self.pending.copy()
        return self.env.step(command)


class SimArmDriver:
    """One simulated arm: velocities are applied at the next ``SimArms.tick``."""

    def __init__(self, arms: SimArms, index: int):
        self.arms = arms
        self.index = index

    def joint_positions(self) -> np.ndarray:
        return self.arms.env.joint_positions()[6 * self.index: 6 * self.index + 6]

    def speed_joints(self, velocities: np.ndarray, acceleration: float, duration: float) -> None:
        with self.arms.lock:
            self.arms.pending[6 * self.index: 6 * self.index + 6] = velocities

    def stop(self) -> None:
        with self.arms.lock:
            self.arms.pending[6 * self.index: 6 * self.index + 6] = 0.0
            self.arms.stops[self.index] += 1


class SimCameras:
    """The simulated cell's two stereo cameras as a camera pair: ``grab()`` renders both views."""

    def __init__(self, env: DualArmCableEnv, width: int = 640, height: int = 480):
        from dloshape.sim.render import CellRenderer

        self.env = env
        self.renderer = CellRenderer(env.model, width, height)
        self.size = (width, height)

    def grab(self) -> tuple[np.ndarray, np.ndarray]:
        from dloshape.sim.scene import STEREO_CAMERAS

        first, second = (self.renderer.render(self.env.data, name) for name in STEREO_CAMERAS)
        return first, second

    def close(self) -> None:
        self.renderer.close()


def dry_run_cell(config: RealCellConfig, cable: CableSpec, seed: int = 0) -> tuple[RealCell, SimArms, SimCameras]:
    """The real cell of ``config`` with the simulator standing in for the robots and the cameras.

    Everything of the real cell runs: the safety layer with ``config.safety``, the control period,
    stereo perception of the markers (one per node) on rendered images. The calibration is the
    simulated cameras' own (``config.calibration`` is not read); waiting for the end of a period
    advances the simulator by one period instead of sleeping, and the cell's clock is the simulator's.

    Returns:
        The cell, the simulated arms (their ``env``), and the cameras (close them when done).
    """
    import dataclasses

    from dloshape.cells.real import build_real_cell
    from dloshape.perception.camera import StereoRig, mujoco_camera
    from dloshape.sim.env import EnvConfig
    from dloshape.sim.scene import STEREO_CAMERAS, SceneConfig

    env = DualArmCableEnv(cable, config=dataclasses.replace(EnvConfig(control_period=config.control_period),
                                                            scene=SceneConfig(markers=cable.n_nodes)))
    env.reset(seed=seed, perturb=0.0)
    arms = SimArms(env)
    cameras = SimCameras(env)
    width, height = cameras.size
    rig = StereoRig(*(mujoco_camera(env.model, env.data, name, width, height) for name in STEREO_CAMERAS))
    cell = build_real_cell(config, cable, cameras=cameras, drivers=(arms.driver("left"), arms.driver("right")),
                           rig=rig, wait=lambda _seconds: arms.tick(), clock=lambda: float(env.data.time))
    return cell, arms, cameras
