"""``dloshape/CableShape-v0``: drive the held cable to a target shape, as a goal-conditioned Gymnasium env.

The episode is a shape-control trial on the simulated cell (:class:`~dloshape.sim.DualArmCableEnv`),
judged by the trial's own rules (:class:`~dloshape.control.judge.TrialJudge`): it terminates on a
held success or on a failure status, and is truncated at the time limit. The observation follows
gymnasium-robotics' goal-conditioned convention.

Glossary: N cable nodes, A = 12 joint-velocity entries (the left arm's 6, then the right's).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from dloshape.cable_spec import CableSpec
from dloshape.control.judge import TrialJudge, shape_errors
from dloshape.core import DEFAULT_COMMAND_BOUND, N_JOINTS, Observation
from dloshape.errors import ConfigError, SimulationDivergedError
from dloshape.experiments.targets import make_target, start_trial
from dloshape.sim.env import DualArmCableEnv, EnvConfig

__all__ = ["REWARD_TYPES", "CableShapeEnv"]

REWARD_TYPES = ("dense", "sparse")


class CableShapeEnv(gym.Env[dict[str, np.ndarray], np.ndarray]):
    """Shape control of a cable held by a UR5e (left) and an RB5-850E (right).

    Spaces (all in the world frame: metres, seconds, radians):

    - action: ``Box(-command_bound, command_bound, (12,), float64)``, joint velocities in rad/s, left
      arm then right arm; an action outside the box is clipped to it.
    - observation: a ``Dict`` of ``observation`` (6N + 12,) = node positions (3N,), node velocities
      (3N,), joint positions (12,); ``achieved_goal`` (3N,), the node positions; ``desired_goal``
      (3N,), the target's node positions. Node j of (N, 3) is entries 3j..3j+2.

    Reward: ``dense``, minus RMSE(X_d, X_k) in metres; ``sparse``, -1 while the RMSE is at least the
    tolerance, 0 below it (gymnasium-robotics' convention). ``info`` holds ``error`` (the RMSE, m),
    ``is_success`` (the trial's held success), ``failure`` (``None``, a failure status such as
    ``overextended``, ``diverged``, or ``timeout``), ``time`` (s), and what else the cell observed:
    ``joint_velocities`` (12,) rad/s, ``command`` (12,), the joint velocities applied after the
    cell's own clipping, ``status`` (the :class:`~dloshape.core.Status` flags as a dict of bools)
    and ``end_gap`` (m).

    Args:
        cable: A cable preset name (see ``dloshape.CABLES``) or a :class:`~dloshape.sim.CableSpec`.
        target: Where targets come from: ``"random"`` (target ``k`` of
            :func:`~dloshape.experiments.targets.make_target`, ``k`` drawn from the episode's seed),
            an int (that target, every episode; as ``dloshape control --target K``) or an (N, 3)
            array of node positions. ``reset(options={"target": ...})`` overrides it for one episode.
        start: The start configuration: ``None`` (the nominal home configuration), ``"random"`` (a
            perturbed start drawn from the episode's seed) or an int (start configuration ``k``, as
            ``dloshape control --seed K``).
        tolerance: e, metres: success when RMSE(X_d, X_k) < e (the paper's 4 cm).
        hold: Seconds the RMSE must stay below e for success (0: one observation).
        time_limit: Simulated seconds before the episode is truncated (the paper's T = 70 s).
        reward_type: ``dense`` or ``sparse``.
        command_bound: epsilon, rad/s per joint: the action box (the controller's bound by default).
        env_config: Settings of the simulated cell (its control period sets the step length).
        render_mode: ``None`` or ``"rgb_array"``.
        width: Rendered image width, pixels.
        height: Rendered image height, pixels.
        camera: The cell's camera that renders (``front``, ...).
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, cable: CableSpec | str = "original", target: str | int | np.ndarray = "random",
                 start: str | int | None = None, tolerance: float = 0.04, hold: float = 0.0,
                 time_limit: float = 70.0, reward_type: str = "dense",
                 command_bound: float = DEFAULT_COMMAND_BOUND, env_config: EnvConfig | None = None,
                 render_mode: str | None = None, width: int = 480, height: int = 360, camera: str = "front"):
        if not (0 < tolerance < math.inf and 0 < time_limit < math.inf):
            raise ConfigError(f"time_limit and tolerance must be positive finite numbers, got {time_limit} and "
                              f"{tolerance}")
        if not 0 <= hold < time_limit:
            raise ConfigError(f"hold must be in [0, time_limit) seconds, got {hold}")
        if reward_type not in REWARD_TYPES:
            raise ConfigError(f"reward_type must be one of {', '.join(REWARD_TYPES)}, got {reward_type!r}")
        if not 0 < command_bound < math.inf:
            raise ConfigError(f"command_bound must be a positive finite speed in rad/s, got {command_bound}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ConfigError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if not ((isinstance(start, int) and start >= 0) or start in (None, "random")) or isinstance(start, bool):
            raise ConfigError(f"start must be None, 'random' or a start index >= 0, got {start!r}")
        self.cell = DualArmCableEnv(cable, config=env_config)
        self.cable = self.cell.cable
        n = self.cell.n_nodes
        self._fixed_target = None if isinstance(target, (str, int)) else self._check_target(target)
        if (isinstance(target, str) and target != "random") or isinstance(target, bool) \
                or (isinstance(target, int) and target < 0):
            raise ConfigError(f"target must be 'random', a target index >= 0 or an ({n}, 3) array, got {target!r}")
        self.target_source = target
        self.start = start
        self.tolerance = float(tolerance)
        self.hold = float(hold)
        self.time_limit = float(time_limit)
        self.reward_type = reward_type
        self.render_mode = render_mode
        self.camera = camera
        self._size = (width, height)
        period = self.cell.control_period
        self.metadata = {**self.metadata, "render_fps": 1 / period}
        self.max_steps = round(self.time_limit / period)
        self.hold_steps = round(self.hold / period)
        bound = float(command_bound)
        self.action_space: spaces.Box = spaces.Box(-bound, bound, (N_JOINTS,), dtype=np.float64)
        goal = spaces.Box(-np.inf, np.inf, (3 * n,), dtype=np.float64)
        self.observation_space = spaces.Dict({  # type: ignore[assignment]
            "observation": spaces.Box(-np.inf, np.inf, (6 * n + N_JOINTS,), dtype=np.float64),
            "achieved_goal": goal,
            "desired_goal": goal,
        })
        self.target = np.zeros((n, 3))
        self.target_joints: np.ndarray | None = None
        self._judge: TrialJudge | None = None
        self._ended = False
        self._renderer: Any = None

    # ----------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Start an episode: the cell at its start configuration, a target chosen.

        Args:
            seed: Seeds the episode's draws (the random target and start); the same seed gives the
                same episode.
            options: ``{"target": (N, 3) array, "target_joints": (12,) array}`` to set this episode's
                target (and the joints recorded with it).
        """
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"target", "target_joints"}
        if unknown:
            raise ConfigError(f"unknown reset options {', '.join(sorted(unknown))}; known: target, target_joints")
        # Both draws are made every episode, so that a fixed target does not shift the start's stream.
        target_index = int(self.np_random.integers(2**31))
        start_index = int(self.np_random.integers(2**31))
        if "target" in options:
            self.target = self._check_target(options["target"])
            joints = options.get("target_joints")
            self.target_joints = None if joints is None else np.asarray(joints, dtype=float).reshape(N_JOINTS)
        elif self._fixed_target is not None:
            self.target, self.target_joints = self._fixed_target, None
        else:
            index = target_index if self.target_source == "random" else int(self.target_source)
            made = make_target(self.cable, index)
            self.target, self.target_joints = made.positions, made.joint_positions
        if self.start is None:
            first = self.cell.reset()
        else:
            first = start_trial(self.cell, start_index if self.start == "random" else int(self.start))
        self._judge = TrialJudge(self.target, self.tolerance, self.hold_steps, self.max_steps, first)
        self._ended = False
        return self._obs(first), self._info(first)

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Apply joint velocities ``action`` (12,) for one control period.

        Raises:
            ConfigError: Before ``reset``, after the episode ended, or a wrong-shaped or non-finite action.
        """
        judge = self._judge
        if judge is None:
            raise ConfigError("call reset() before step()")
        if self._ended:
            raise ConfigError("the episode has ended; call reset()")
        bound = float(self.action_space.high[0])
        u = np.asarray(action, dtype=float)
        if u.shape != (N_JOINTS,):
            raise ConfigError(f"action must have shape ({N_JOINTS},), got {u.shape}")
        if not np.isfinite(u).all():
            raise ConfigError("action contains NaN or inf")
        try:
            obs = self.cell.step(np.clip(u, -bound, bound))
            judge.observe(obs)
        except SimulationDivergedError:
            judge.diverged()
            last = self.cell.last_observation
            assert last is not None
            obs = last
        observation, info = self._obs(obs), self._info(obs)
        reward = float(self.compute_reward(observation["achieved_goal"], observation["desired_goal"], info))
        terminated = judge.success or judge.failure is not None
        truncated = judge.timed_out
        self._ended = terminated or truncated
        return observation, reward, terminated, truncated, info

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray,
                       info: Any = None) -> np.ndarray:
        """The reward of achieved goals against desired goals, both (..., 3N) -> (...)."""
        del info  # the reward depends on the goals only (as hindsight relabelling needs)
        n = self.cell.n_nodes
        achieved = np.asarray(achieved_goal, dtype=float).reshape(*np.shape(achieved_goal)[:-1], n, 3)
        desired = np.asarray(desired_goal, dtype=float).reshape(*np.shape(desired_goal)[:-1], n, 3)
        error = shape_errors(achieved, desired)
        if self.reward_type == "sparse":
            return -(error >= self.tolerance).astype(float)
        return -error

    def render(self) -> np.ndarray | None:
        """(H, W, 3) uint8 image of the cell from ``camera`` (``render_mode="rgb_array"``), else ``None``."""
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            from dloshape.sim.render import CellRenderer  # the renderer needs OpenGL: opened on first use

            self._renderer = CellRenderer(self.cell.model, *self._size)
        image: np.ndarray = self._renderer.render(self.cell.data, self.camera)
        return image

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ----------------------------------------------------------------------------------------
    def _check_target(self, target: Any) -> np.ndarray:
        n = self.cell.n_nodes
        try:
            array = np.array(target, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(f"target must be an ({n}, 3) array of numbers") from None
        if array.shape != (n, 3):
            raise ConfigError(f"target must have shape ({n}, 3) for the {self.cable.name!r} cable, got {array.shape}")
        if not np.isfinite(array).all():
            raise ConfigError("target contains NaN or inf")
        return array

    def _obs(self, obs: Observation) -> dict[str, np.ndarray]:
        return {
            "observation": np.concatenate([obs.positions.ravel(), obs.velocities.ravel(), obs.joint_positions]),
            "achieved_goal": obs.positions.ravel().copy(),
            "desired_goal": self.target.ravel().copy(),
        }

    def _info(self, obs: Observation) -> dict[str, Any]:
        judge = self._judge
        assert judge is not None
        return {"error": judge.error, "is_success": judge.success, "failure": judge.outcome, "time": obs.time,
                "joint_velocities": obs.joint_velocities.copy(), "command": obs.command.copy(),
                "status": dataclasses.asdict(obs.status), "end_gap": obs.end_gap}
