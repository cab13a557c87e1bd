"""Algorithm 1 against a cell: MPC (+ online learning, + interpolation) until the shape is reached.

A trial succeeds when RMSE(X_d, X_k) < tolerance (on the cable's own nodes); it fails on timeout,
an arm-table collision, arm-arm contact, cable overextension, a joint limit or divergence.
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dloshape.control.controllers import (
    ApproachConfig,
    Controller,
    EndController,
    FinalApproach,
    JacobianController,
    MPCController,
    OracleController,
    RateLimit,
    SettleConfig,
    SettleGate,
    StepInput,
)
from dloshape.control.ends import EndServo, EndServoConfig, GripperKinematics
from dloshape.control.interpolate import interpolation_matrix, resample_nodes
from dloshape.control.judge import TrialJudge
from dloshape.control.mpc import HOLD_MPC, MPC, ExactCheck, MPCConfig
from dloshape.control.online import OnlineConfig, OnlineLearner
from dloshape.control.servo import JacobianConfig, JacobianServo, JointServo, OracleConfig
from dloshape.core import N_JOINTS, Cell, Observation, end_node_span
from dloshape.errors import ConfigError, SimulationDivergedError
from dloshape.models.base import DynamicsModel
from dloshape.models.fast import PRECISIONS, EagerPredictor, make_fast, resolve_precision
from dloshape.runtime import check_device, torch_threads

__all__ = ["DEFAULT_METHOD", "METHODS", "Method", "TrialConfig", "TrialResult",
           "default_trial", "run_trial"]


@dataclass(frozen=True)
class Method:
    """Who computes the commands, and with what.

    ``controller``: ``mpc`` (the paper's DE-MPC), ``jacobian`` (Jacobian servoing with Broyden
    updates, :class:`~dloshape.control.servo.JacobianServo`) or ``oracle`` (a joint servo to the
    target's recorded joints, :class:`~dloshape.control.servo.JointServo`). ``online``: the MPC's
    online learning of the last layer (OL); ``interpolate``: node-count interpolation (I). Written
    as in the paper (``mpc``, ``mpc+ol``, ``mpc+i``, ``mpc+ol+i``; ``jacobian``, ``jacobian+i``,
    ``ends``, ``oracle``): :meth:`parse` reads that name, ``str`` gives it back.
    """

    online: bool = False
    interpolate: bool = False
    controller: str = "mpc"

    @classmethod
    def parse(cls, name: str | Method) -> Method:
        if isinstance(name, Method):
            return name
        if name not in METHODS:
            raise ConfigError(f"method must be one of {', '.join(METHODS)}, got {name!r}")
        parts = str(name).split("+")
        return cls(online="ol" in parts, interpolate="i" in parts, controller=parts[0])

    def __str__(self) -> str:
        return self.controller + "+ol" * self.online + "+i" * self.interpolate


MODEL_FREE = ("ends", "oracle")  # controllers that never call the model

METHODS = ("mpc", "mpc+ol", "mpc+i", "mpc+ol+i", "jacobian", "jacobian+i", "ends", "oracle")


@dataclass(frozen=True)
class TrialConfig:
    """Attributes:
        method: A :class:`Method`, or its name (see :data:`METHODS`).
        time_limit: Seconds before the trial counts as failed (the paper's T = 70 s in simulation).
        tolerance: e, metres: success when RMSE(X_d, X_k) < e (the paper's 4 cm).
        hold: Seconds the RMSE must stay below e for success (0: one observation, the paper's rule;
            Yu et al. hold it for the last 1 s).
        latency: K, control steps: the command applied now was computed from the measurement K
            steps old (the paper's real system: K = 1 at 5 Hz). 0: the newest measurement.
        noise: Standard deviation of Gaussian noise on every node position the controller sees,
            metres (success is judged on the cell's own observation).
        noise_seed: Seed of that noise.
        interpolation: ``index`` (Eq. 8) or ``arclength``.
        mpc: MPC settings (default ``HOLD_MPC``, "move, then stop"; the paper's is ``PAPER_MPC``).
        online: Online-learning settings.
        jacobian: Jacobian-servo settings.
        oracle: Oracle settings.
        ends: End-servo settings (``method="ends"``).
        fast_threads: Threads of the model's fast path (1, or 2 where a core is free: not in
            parallel trials).
        precision: The model's arithmetic in the MPC: ``fp32`` (exact), ``bf16`` (bfloat16 GEMMs on
            AMX or AVX512-BF16, float32 accumulation and residual), ``bf16-checked`` (bf16, and the
            MPC settles in fp32 the comparisons bf16's error could decide otherwise; other
            controllers take plain bf16:
            :class:`~dloshape.control.mpc.ExactCheck`) or ``auto`` (the default: bf16-checked
            where the native kernel runs it on AMX tiles, fp32 elsewhere and on a GPU).
        settle: The stop-and-settle rule around the controller (:class:`~dloshape.control.controllers.SettleGate`;
            ``None``: none, the paper's loop).
        approach: The MPC's final approach (:class:`~dloshape.control.controllers.FinalApproach`:
            a Jacobian servo on the cell's measured motion near the target; ``None``: the MPC
            all the way).
        max_command_step: Smoothness, rad/s: no joint's command changes by more than this from one
            control step to the next (:class:`~dloshape.control.controllers.RateLimit`; the MPC
            plans within it; ``None``: any change within |U| <= epsilon).
        device: Where the model runs: ``cpu`` (the fast paths above), or ``cuda`` / ``cuda:N``: the
            model is moved there and the MPC's rollouts, the Jacobian's probes and online learning
            run there in float32 (PyTorch's own kernels; ``precision`` must then be ``fp32``).
    """

    method: Method = Method()
    time_limit: float = 70.0
    tolerance: float = 0.04
    hold: float = 0.0
    latency: int = 0
    noise: float = 0.0
    noise_seed: int = 0
    interpolation: str = "index"
    mpc: MPCConfig = HOLD_MPC
    online: OnlineConfig = field(default_factory=OnlineConfig)
    jacobian: JacobianConfig = field(default_factory=JacobianConfig)
    oracle: OracleConfig = field(default_factory=OracleConfig)
    ends: EndServoConfig = field(default_factory=EndServoConfig)
    fast_threads: int = 1
    precision: str = "auto"
    device: str = "cpu"
    settle: SettleConfig | None = field(default_factory=SettleConfig)
    max_command_step: float | None = None
    approach: ApproachConfig | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "method", Method.parse(self.method))
        check_device(self.device)  # a device this machine lacks is refused before any trial starts
        if self.device != "cpu" and self.precision in ("bf16", "bf16-checked"):
            raise ConfigError(f"precision {self.precision} is the CPU's bfloat16 path; on {self.device} use fp32")
        if self.precision not in PRECISIONS:
            raise ConfigError(f"precision must be one of {', '.join(PRECISIONS)}, got {self.precision!r}")
        if not (0 < self.time_limit < np.inf and 0 < self.tolerance < np.inf):
            raise ConfigError(f"time_limit and tolerance must be positive finite numbers, got {self.time_limit} "
                              f"and {self.tolerance}")
        if not (0 <= self.hold < self.time_limit):
            raise ConfigError(f"hold must be in [0, time_limit) seconds, got {self.hold}")
        if isinstance(self.latency, bool) or not isinstance(self.latency, (int, np.integer)) \
                or not 0 <= self.latency <= 100:
            raise ConfigError(f"latency must be a whole number of control steps in 0..100, got {self.latency!r}")
        if not 0 <= self.noise < 1:
            raise ConfigError(f"noise must be in [0, 1) m, got {self.noise}")
        if self.max_command_step is not None and not 0 < self.max_command_step < np.inf:
            raise ConfigError(f"max_command_step must be a positive number of rad/s, got {self.max_command_step}")
        if self.fast_threads not in (1, 2):
            raise ConfigError(f"fast_threads must be 1 or 2, got {self.fast_threads}")


@dataclass
class TrialResult:
    """A trial's outcome.

    Attributes:
        success: The RMSE stayed below e for ``hold`` seconds within the time limit.
        failure: Why not (``timeout``, ``overextended``, ...), ``None`` on success.
        final_error_m: RMSE at the end.
        time_s: Seconds the trial ran.
        steps: Control steps.
        mpc_step_ms_mean: The controller's compute per step, ms (MPC or baseline).
        errors: RMSE at every observation, from the start.
        shapes: Node positions at every observation.
        online_restorations: Online-learning steps undone by its guard.
        time_to_threshold_s: First time the RMSE was below e (``None``: never).
        mean_error_m: The RMSE averaged over the trial's observations.
        settled_steps: Control steps the stop-and-settle rule held the arms still.
        max_command_step: The largest change of one joint's applied command between consecutive
            control steps, rad/s, from rest before the first (smoothness: a change of c rad/s in one period
            is a setpoint acceleration of c / period).
        rms_command_step: The RMS over steps and joints of that change, rad/s.
    """

    success: bool
    failure: str | None
    final_error_m: float
    time_s: float
    steps: int
    mpc_step_ms_mean: float
    errors: list[float]
    shapes: list[np.ndarray]
    online_restorations: int = 0
    time_to_threshold_s: float | None = None
    mean_error_m: float = float("nan")
    settled_steps: int = 0
    max_command_step: float = 0.0
    rms_command_step: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"success": self.success, "failure": self.failure, "final_error_m": self.final_error_m,
                "time_s": self.time_s, "steps": self.steps, "mpc_step_ms_mean": self.mpc_step_ms_mean,
                "online_restorations": self.online_restorations, "time_to_threshold_s": self.time_to_threshold_s,
                "mean_error_m": self.mean_error_m, "settled_steps": self.settled_steps,
                "max_command_step": self.max_command_step, "rms_command_step": self.rms_command_step}


DEFAULT_METHOD = "ends"
"""What ``dloshape control`` and ``dloshape demo`` run without ``--method``: the end servo, which held
more targets than any MPC candidate and at least as many as the oracle under the strict protocol
(docs/results/hold-study.md); the learned model's MPC is ``--method mpc``."""


def default_trial(method: str | Method | None = None, **settings: Any) -> TrialConfig:
    """The trial protocol a method runs by default, with ``settings`` on top.

    The end servo settles by itself (it moves only on the arms' kinematics and re-reads the cable at
    rest), so it runs without the stop-and-settle gate, and without the rate limit, which made it
    overshoot after each reading (the hold study's ``ends+smooth``); every other method runs as
    :class:`TrialConfig` sets it (the MPC's plan ``hold`` and the gate)."""
    parsed = Method.parse(DEFAULT_METHOD if method is None else method)
    loop: dict[str, Any] = {"settle": None} if parsed.controller == "ends" else {}
    return TrialConfig(method=parsed, **{**loop, **settings})


def run_trial(env: Cell, model: DynamicsModel, target: np.ndarray, config: TrialConfig,
              start: Observation | None = None,
              on_step: Callable[[int, Observation, float], None] | None = None,
              target_joints: np.ndarray | None = None) -> TrialResult:
    """Drive the cell ``env`` (simulated or real) from ``start`` (or its last observation) to
    ``target`` (n_env, 3). ``target_joints``: the joint configuration recorded with the target
    (the oracle needs it). The arms are stopped when the trial ends, however it ends."""
    spec = model.spec
    n_env = env.n_nodes
    method = config.method
    try:
        target = np.asarray(target, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"target must be an ({n_env}, 3) array of numbers, got {np.asarray(target).dtype} "
                          "values") from None
    if target.shape != (n_env, 3):
        raise ConfigError(f"target must have shape ({n_env}, 3) for the {env.cable.name!r} cable, got {target.shape}")
    if not np.isfinite(target).all():
        raise ConfigError("target contains NaN or inf")
    if n_env != spec.nodes and not method.interpolate and method.controller not in MODEL_FREE:
        raise ConfigError(f"the cable has {n_env} nodes and the model {spec.nodes}: use --method "
                          f"{method.controller}+i" + (" or mpc+ol+i" if method.controller == "mpc" else ""))
    if method.controller == "oracle" and target_joints is None:
        raise ConfigError("the oracle needs the joint configuration recorded with the target")
    if method.controller == "ends" and not isinstance(env, GripperKinematics):
        raise ConfigError(f"--method ends needs a cell that knows its arms' kinematics (grip_frames, "
                          f"twist_to_command); {type(env).__name__} does not: use --method mpc")
    if spec.state == "pos-vel":
        state_of = lambda o: np.concatenate([o.positions, o.velocities], axis=-1)  # noqa: E731
    else:
        state_of = lambda o: o.positions  # noqa: E731

    def to_model(x: np.ndarray) -> np.ndarray:
        return resample_nodes(x, spec.nodes, config.interpolation) if n_env != spec.nodes else x

    obs = start or env.last_observation
    if obs is None:
        raise ConfigError("the cell has no observation yet: reset it or pass start")
    noise = np.random.default_rng(config.noise_seed)

    def measured(o: Observation) -> Observation:
        """What the controller sees of observation ``o``: its node positions with the configured noise."""
        if config.noise == 0:
            return o
        return dataclasses.replace(o, positions=o.positions + noise.normal(0.0, config.noise, o.positions.shape))

    m = spec.history
    seen = [measured(obs)]  # seen[j]: the controller's view of observation j
    # Model states and applied commands, with m - 1 entries at rest before the start: states[i + m - 1]
    # is observation i, and commands[i + m - 1] the command applied after it.
    states = [to_model(state_of(seen[0]))] * m
    commands = [np.zeros(N_JOINTS)] * (m - 1)
    device = check_device(config.device)
    check = exact = None
    if device.type == "cpu":
        predictor = make_fast(model, threads=config.fast_threads, precision=config.precision)
        if resolve_precision(model, config.precision) == "bf16-checked" and method.controller == "mpc":
            # the MPC's fp32 referee, on as many threads as the bf16 predictor (the Jacobian servo
            # has no comparisons to settle: it takes plain bf16)
            exact = make_fast(model, threads=predictor.threads, precision="fp32")
            check = ExactCheck(exact)
    else:  # a copy: the caller's model stays where it is (online learning then adapts the copy)
        import copy

        model = copy.deepcopy(model).to(device)
        predictor = EagerPredictor(model)
    controller: Controller
    learner = None
    if method.controller == "mpc":
        if method.online:
            learner = OnlineLearner(model, config.online, device=device, predictors=(predictor, exact))
        to_cost = interpolation_matrix(spec.nodes, n_env, config.interpolation) if n_env != spec.nodes else None
        mpc = MPC(predictor, m, target, config.mpc.stretch_ratio * end_node_span(env.cable), config.mpc, to_cost,
                  device=device, check=check, control_period=env.control_period,
                  max_command_step=config.max_command_step)
        controller = MPCController(mpc, learner)
        if config.approach is not None:
            controller = FinalApproach(controller, predictor, m, to_model(target), target, config.approach)
    elif method.controller == "jacobian":
        controller = JacobianController(JacobianServo(predictor, m, to_model(target), np.stack(states[-m:]),
                                                      config.jacobian, device=device))
    elif method.controller == "ends":
        assert isinstance(env, GripperKinematics)
        controller = EndController(EndServo(env, target, seen[0].positions, config.ends))
    else:
        assert target_joints is not None
        controller = OracleController(JointServo(target_joints, config.oracle))
    if config.settle is not None:
        controller = SettleGate(controller, target, config.settle)
    if config.max_command_step is not None:
        controller = RateLimit(controller, config.max_command_step)
    judge = TrialJudge(target, config.tolerance, round(config.hold / env.control_period),
                       round(config.time_limit / env.control_period), obs)
    errors = [judge.error]
    shapes = [obs.positions.copy()]
    solve_ms: list[float] = []
    applied: list[np.ndarray] = []  # the commands the cell applied (after its clipping)
    with contextlib.ExitStack() as stack:
        stack.callback(env.stop)  # however the trial ends, the arms come to rest
        if predictor.threads == 2:
            # The fast path's two threads take both cores; PyTorch's own pool (the small tensor work
            # around each call) would spin on the same cores and make every step slower.
            stack.enter_context(torch_threads(1))
        while not judge.done:
            steps = judge.steps
            t = max(steps - config.latency, 0)  # the newest observation the controller has: K steps old
            ti = t + m - 1
            past = np.stack(commands[ti - m + 1:ti]) if m > 1 else np.zeros((0, N_JOINTS))
            u = controller.step(StepInput(np.stack(states[ti - m + 1:ti + 1]), past, seen[t]))
            solve_ms.append(controller.last_solve_ms)
            commands.append(u)
            try:
                obs = env.step(u)
            except SimulationDivergedError:
                judge.diverged()
                break
            steps += 1
            applied.append(obs.command)
            seen.append(measured(obs))
            states.append(to_model(state_of(seen[-1])))
            arrived = steps - config.latency  # the observation that reaches the controller now
            if arrived >= 1:  # learn from it: the window of m states before it, and their commands
                newest = arrived + m - 1
                window = slice(newest - m, newest)
                controller.learn(np.stack(states[window]), np.stack(commands[window]), states[newest])
            errors.append(judge.observe(obs))
            shapes.append(obs.positions.copy())
            if on_step is not None:
                on_step(steps, obs, errors[-1])
    first = next((k for k, e in enumerate(errors) if e < config.tolerance), None)
    changes = np.diff(np.stack([np.zeros(N_JOINTS), *applied]), axis=0) if applied else np.zeros((1, N_JOINTS))
    success = judge.success
    return TrialResult(success=success, failure=judge.outcome, final_error_m=errors[-1],
                       time_s=judge.steps * env.control_period, steps=judge.steps,
                       mpc_step_ms_mean=float(np.mean(solve_ms)) if solve_ms else 0.0, errors=errors, shapes=shapes,
                       online_restorations=learner.restorations if learner else 0,
                       time_to_threshold_s=None if first is None else first * env.control_period,
                       mean_error_m=float(np.mean(errors)),
                       settled_steps=controller.stopped if isinstance(controller, (SettleGate, RateLimit)) else 0,
                       max_command_step=float(np.abs(changes).max()),
                       rms_command_step=float(np.sqrt((changes ** 2).mean())))
