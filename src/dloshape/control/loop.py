"""Algorithm 1 against a cell: MPC (+ online learning, + interpolation) until the shape is reached.

A trial succeeds when RMSE(X_d, X_k) < tolerance (on the cable's own nodes); it fails on timeout,
an arm-table collision, arm-arm contact, cable overextension, a joint limit or divergence.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dloshape.control.interpolate import interpolation_matrix, resample_nodes
from dloshape.control.mpc import MPC, MPCConfig
from dloshape.control.online import OnlineConfig, OnlineLearner
from dloshape.core import N_JOINTS, Cell, Observation
from dloshape.errors import ConfigError, SimulationDivergedError
from dloshape.models.base import DynamicsModel
from dloshape.models.fast import make_fast
from dloshape.runtime import torch_threads

__all__ = ["METHODS", "Method", "TrialConfig", "TrialResult", "run_trial"]


@dataclass(frozen=True)
class Method:
    """A row of Table III: MPC, with or without online learning (OL) and node-count interpolation (I).

    Written as in the paper (``mpc``, ``mpc+ol``, ``mpc+i``, ``mpc+ol+i``): :meth:`parse` reads that
    name, ``str`` gives it back.
    """

    online: bool = False
    interpolate: bool = False

    @classmethod
    def parse(cls, name: str | Method) -> Method:
        if isinstance(name, Method):
            return name
        parts = str(name).split("+")
        known = {"ol": "online", "i": "interpolate"}
        if parts[0] != "mpc" or any(p not in known for p in parts[1:]) or len(set(parts)) != len(parts) \
                or parts[1:] != sorted(parts[1:], key=["ol", "i"].index):
            raise ConfigError(f"method must be one of {', '.join(METHODS)}, got {name!r}")
        return cls(online="ol" in parts, interpolate="i" in parts)

    def __str__(self) -> str:
        return "mpc" + "+ol" * self.online + "+i" * self.interpolate


METHODS = ("mpc", "mpc+ol", "mpc+i", "mpc+ol+i")


@dataclass(frozen=True)
class TrialConfig:
    """Attributes:
        method: A :class:`Method`, or its name (``mpc``, ``mpc+ol``, ``mpc+i`` or ``mpc+ol+i``).
        time_limit: Seconds before the trial counts as failed (the paper's T = 70 s in simulation).
        tolerance: e, metres: success when RMSE(X_d, X_k) < e (the paper's 4 cm).
        interpolation: ``index`` (Eq. 8) or ``arclength``.
        mpc: MPC settings.
        online: Online-learning settings.
        fast_threads: Threads of the model's fast path (1, or 2 where a core is free: not in
            parallel trials).
    """

    method: Method = Method()
    time_limit: float = 70.0
    tolerance: float = 0.04
    interpolation: str = "index"
    mpc: MPCConfig = field(default_factory=MPCConfig)
    online: OnlineConfig = field(default_factory=OnlineConfig)
    fast_threads: int = 1

    def __post_init__(self) -> None:
        object.__setattr__(self, "method", Method.parse(self.method))
        if not (0 < self.time_limit < np.inf and 0 < self.tolerance < np.inf):
            raise ConfigError(f"time_limit and tolerance must be positive finite numbers, got {self.time_limit} "
                              f"and {self.tolerance}")
        if self.fast_threads not in (1, 2):
            raise ConfigError(f"fast_threads must be 1 or 2, got {self.fast_threads}")


@dataclass
class TrialResult:
    success: bool
    failure: str | None
    final_error_m: float
    time_s: float
    steps: int
    mpc_step_ms_mean: float
    errors: list[float]
    shapes: list[np.ndarray]
    online_restorations: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {"success": self.success, "failure": self.failure, "final_error_m": self.final_error_m,
                "time_s": self.time_s, "steps": self.steps, "mpc_step_ms_mean": self.mpc_step_ms_mean,
                "online_restorations": self.online_restorations}


def _error(positions: np.ndarray, target: np.ndarray) -> float:
    return float(np.sqrt(((positions - target) ** 2).sum(-1).mean()))


def run_trial(env: Cell, model: DynamicsModel, target: np.ndarray, config: TrialConfig,
              start: Observation | None = None,
              on_step: Callable[[int, Observation, float], None] | None = None) -> TrialResult:
    """Drive the cell ``env`` (simulated or real) from ``start`` (or its last observation) to
    ``target`` (n_env, 3). The arms are stopped when the trial ends, however it ends."""
    spec = model.spec
    n_env = env.n_nodes
    try:
        target = np.asarray(target, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"target must be an ({n_env}, 3) array of numbers, got {np.asarray(target).dtype} "
                          "values") from None
    if target.shape != (n_env, 3):
        raise ConfigError(f"target must have shape ({n_env}, 3) for the {env.cable.name!r} cable, got {target.shape}")
    if not np.isfinite(target).all():
        raise ConfigError("target contains NaN or inf")
    if n_env != spec.nodes and not config.method.interpolate:
        raise ConfigError(f"the cable has {n_env} nodes and the model {spec.nodes}: use --method mpc+i or mpc+ol+i")
    if spec.state == "pos-vel":
        state_of = lambda o: np.concatenate([o.positions, o.velocities], axis=-1)  # noqa: E731
    else:
        state_of = lambda o: o.positions  # noqa: E731

    def to_model(x: np.ndarray) -> np.ndarray:
        return resample_nodes(x, spec.nodes, config.interpolation) if n_env != spec.nodes else x

    learner = OnlineLearner(model, config.online) if config.method.online else None
    predictor = make_fast(model, threads=config.fast_threads)
    to_cost = interpolation_matrix(spec.nodes, n_env, config.interpolation) if n_env != spec.nodes else None
    n = env.cable.n_nodes
    span = env.cable.length * (n - 1) / n
    mpc = MPC(predictor, spec.history, target, config.mpc.stretch_ratio * span, config.mpc, to_cost)
    obs = start or env.last_observation
    if obs is None:
        raise ConfigError("the cell has no observation yet: reset it or pass start")
    m = spec.history
    states = [to_model(state_of(obs))] * m  # at rest before the start: repeat the first observation
    commands = [np.zeros(N_JOINTS)] * m
    errors = [_error(obs.positions, target)]
    shapes = [obs.positions.copy()]
    solve_ms: list[float] = []
    max_steps = round(config.time_limit / env.control_period)
    success = errors[-1] < config.tolerance
    failure: str | None = None
    steps = 0
    with contextlib.ExitStack() as stack:
        stack.callback(env.stop)  # however the trial ends, the arms come to rest
        if predictor.threads == 2:
            # The fast path's two threads take both cores; PyTorch's own pool (the small tensor work
            # around each call) would spin on the same cores and make every step slower.
            stack.enter_context(torch_threads(1))
        while not success and steps < max_steps:
            u = mpc.step(np.stack(states[-m:]), np.stack(commands[-(m - 1):]) if m > 1 else np.zeros((0, N_JOINTS)))
            solve_ms.append(mpc.last_solve_ms)
            history_states = np.stack(states[-m:])
            commands.append(u)
            try:
                obs = env.step(u)
            except SimulationDivergedError:
                failure = "diverged"
                break
            steps += 1
            new_state = to_model(state_of(obs))
            if learner is not None:
                learner.update(history_states, np.stack(commands[-m:]), new_state)
                predictor.refresh(head_only=True)  # a compiled path keeps its own copy of the head
            states.append(new_state)
            errors.append(_error(obs.positions, target))
            shapes.append(obs.positions.copy())
            if on_step is not None:
                on_step(steps, obs, errors[-1])
            if obs.status.failure is not None:
                failure = obs.status.failure
                break
            success = errors[-1] < config.tolerance
            del states[:-m], commands[:-m]  # only the last m entries are ever read
    if not success and failure is None:
        failure = "timeout"
    return TrialResult(success=success, failure=None if success else failure, final_error_m=errors[-1],
                       time_s=steps * env.control_period, steps=steps,
                       mpc_step_ms_mean=float(np.mean(solve_ms)) if solve_ms else 0.0, errors=errors, shapes=shapes,
                       online_restorations=learner.restorations if learner else 0)


