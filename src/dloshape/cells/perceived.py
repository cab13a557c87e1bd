"""Perception in the loop: the simulated cell observed through its two virtual stereo cameras.

``PerceivedCell`` renders both cameras after every step and replaces the simulator's ground-truth
node positions with the triangulated markers (velocities by finite differences). When the
markers cannot all be seen and matched, the observation keeps the last perceived shape and says
``status.perception_lost`` (a failure), so the controller never acts on a wrong shape.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from dloshape.cable_spec import CableSpec
from dloshape.core import Observation
from dloshape.errors import ConfigError
from dloshape.perception.camera import StereoRig, mujoco_camera
from dloshape.perception.stereo import PerceptionResult, StereoPerception
from dloshape.sim.env import DualArmCableEnv
from dloshape.sim.scene import STEREO_CAMERAS

__all__ = ["PerceivedCell"]


class PerceivedCell:
    """A :class:`~dloshape.core.Cell` whose node positions come from stereo perception.

    Args:
        env: A simulated cell built with ``SceneConfig(markers=n)`` (one marker per observed node).
        width, height: Camera resolution in pixels.
    """

    def __init__(self, env: DualArmCableEnv, width: int = 640, height: int = 480):
        from dloshape.sim.render import CellRenderer

        if env.config.scene.markers != env.n_nodes:
            raise ConfigError(f"perception needs one marker per node: build the cell with SceneConfig(markers="
                              f"{env.n_nodes}), it has {env.config.scene.markers}")
        ball = env.cable.diameter / 2 + env.config.scene.marker_margin
        spacing = env.cable.length / env.n_nodes
        if spacing < 2.5 * ball:
            raise ConfigError(f"{env.n_nodes} marker balls of {200 * ball:.1f} cm on {100 * env.cable.length:.0f} cm "
                              f"of cable would touch each other (spacing {100 * spacing:.1f} cm); stereo perception is "
                              "for sparse markers, such as the real cables' n = 7")
        self.env = env
        self.cable: CableSpec = env.cable
        self.renderer = CellRenderer(env.model, width, height)
        self.rig = StereoRig(*(mujoco_camera(env.model, env.data, name, width, height) for name in STEREO_CAMERAS))
        self.perception = StereoPerception(self.rig, env.n_nodes, spacing=env.cable.length / env.n_nodes)
        self.last_result: PerceptionResult | None = None
        self._last: Observation | None = None

    @property
    def n_nodes(self) -> int:
        return self.env.n_nodes

    @property
    def control_period(self) -> float:
        return self.env.control_period

    @property
    def last_observation(self) -> Observation | None:
        return self._last

    def perceive(self, truth: Observation) -> Observation:
        """The observation ``truth`` with its nodes replaced by what the cameras see."""
        images = [self.renderer.render(self.env.data, name) for name in STEREO_CAMERAS]
        result = self.perception(images[0], images[1], self.env.grip_positions()[0])
        self.last_result = result
        previous = self._last
        if result.nodes is None:
            positions = previous.positions if previous is not None else np.full_like(truth.positions, np.nan)
            velocities = np.zeros_like(truth.velocities)
            status = dataclasses.replace(truth.status, perception_lost=True)
        else:
            positions = result.nodes
            velocities = (np.zeros_like(positions) if previous is None
                          else (positions - previous.positions) / self.control_period)
            status = truth.status
        self._last = dataclasses.replace(truth, positions=positions, velocities=velocities, status=status)
        return self._last

    def reset(self, seed: int | None = None, perturb: float = 0.0) -> Observation:
        self._last = None
        return self.perceive(self.env.reset(seed=seed, perturb=perturb))

    def step(self, command: np.ndarray) -> Observation:
        return self.perceive(self.env.step(command))

    def stop(self) -> None:
        self.env.stop()

    def grip_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """The grippers' poses: the arms' own kinematics, not the cameras (``--method ends``)."""
        return self.env.grip_frames()

    def twist_to_command(self, twists: np.ndarray, *, limit_zone: float = 0.0) -> np.ndarray:
        return self.env.twist_to_command(twists, limit_zone=limit_zone)

    def close(self) -> None:
        self.renderer.close()
