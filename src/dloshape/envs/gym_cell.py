"""A Gymnasium ``dloshape/CableShape-v0`` environment seen as a :class:`~dloshape.core.Cell`.

``run_trial`` drives a cell; wrapped in :class:`GymCell`, it drives the Gymnasium environment through
``env.step`` (any wrappers included), so our own controllers run through the Gym interface unchanged.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from dloshape.cable_spec import CableSpec
from dloshape.core import Observation, Status
from dloshape.errors import ConfigError, SimulationDivergedError

__all__ = ["GymCell"]


class GymCell:
    """The :class:`~dloshape.core.Cell` whose ``step`` is ``env.step``.

    The environment judges its episode by the same rules as ``run_trial``; give both the same
    tolerance, hold and time limit, so that the episode ends where the trial does (a step after the
    episode ended is refused).

    Args:
        env: A ``dloshape/CableShape-v0`` environment (``gymnasium.make`` output, wrappers allowed).
    """

    def __init__(self, env: gym.Env[Any, Any]):
        from dloshape.envs.cable_shape import CableShapeEnv

        base = env.unwrapped
        if not isinstance(base, CableShapeEnv):
            raise ConfigError(f"GymCell needs a dloshape/CableShape-v0 environment, got {type(base).__name__}")
        self.env = env
        self._base = base
        self.cable: CableSpec = base.cable
        self._last: Observation | None = None

    @property
    def n_nodes(self) -> int:
        return self._base.cell.n_nodes

    @property
    def control_period(self) -> float:
        return self._base.cell.control_period

    @property
    def last_observation(self) -> Observation | None:
        return self._last

    @property
    def target(self) -> np.ndarray:
        """(N, 3) the current episode's target (the env's ``desired_goal``)."""
        return self._base.target.copy()

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> Observation:
        """``env.reset``; returns the cell's first observation."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._last = self._observation(obs, info)
        return self._last

    def step(self, command: np.ndarray) -> Observation:
        """``env.step(command)``; returns the cell's observation.

        Raises:
            SimulationDivergedError: The environment ended the episode on divergence.
        """
        obs, _, _, _, info = self.env.step(command)
        self._last = self._observation(obs, info)
        if info["failure"] == "diverged":
            raise SimulationDivergedError("simulation diverged (the environment ended the episode)")
        return self._last

    def stop(self) -> None:
        """Bring both arms to rest (the simulated servos hold their setpoints)."""
        self._base.cell.stop()

    def _observation(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> Observation:
        """The cell's observation, rebuilt from the Gym observation and its info."""
        n = self.n_nodes
        flat = obs["observation"]
        return Observation(positions=flat[:3 * n].reshape(n, 3), velocities=flat[3 * n:6 * n].reshape(n, 3),
                           joint_positions=flat[6 * n:].copy(), joint_velocities=np.asarray(info["joint_velocities"]),
                           command=np.asarray(info["command"]), time=float(info["time"]),
                           status=Status(**info["status"]), end_gap=float(info["end_gap"]))
