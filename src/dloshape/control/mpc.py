"""Receding-horizon MPC over a batched model callable, solved by differential evolution (Eq. 6-7).

The model enters as ``predict(states (B, M, N, D), commands (B, M, A)) -> (B, N, D)``; the MPC
never imports a model class. At control step t, with the measured X_{t-M+1..t} and the applied
U_{t-M+1..t-1}, a candidate U_t..U_{t+H-1} is scored by rolling the model out H steps
(predictions fed back) and summing RMSE(X_d, X_hat_{t+i}) plus the stretch penalty. A whole DE
generation is one batched rollout of the population.

With an :class:`ExactCheck`, the population is scored by a fast approximate model (bfloat16) and
the comparisons its error could decide otherwise are scored again by the exact model (fp32): DE
then takes the exact model's path wherever the stated error bounds hold.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from dloshape.control.cost import end_span, mpc_cost, settle_cost
from dloshape.control.differential_evolution import DEConfig, differential_evolution
from dloshape.core import D_L_RATIO, DEFAULT_COMMAND_BOUND, N_JOINTS
from dloshape.errors import ConfigError
from dloshape.models.base import rollout

__all__ = ["HOLD_MPC", "MAX_HORIZON", "MPC", "MPC_PRESETS", "PAPER_MPC", "ExactCheck", "MPCConfig", "Predictor",
           "rollout"]

MAX_HORIZON = 100  # predicted steps; 20 times the paper's H = 5 (each step of the horizon is one more rollout)

Predictor = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


@dataclass(frozen=True)
class MPCConfig:
    """MPC settings (defaults as documented in the README).

    Attributes:
        horizon: H, predicted steps (1 to ``MAX_HORIZON``).
        command_bound: epsilon, |U| <= epsilon per joint, rad/s.
        stretch_ratio: d_L as a fraction of the largest node span of the cable.
        stretch_penalty: lambda, added to the cost when ||x_1 - x_n|| >= d_L.
        blocks: Move blocking: the move window is split into this many blocks of (nearly) equal
            length, each with its own command (12 variables a block): 1 holds one command over the
            window (the paper's), ``move_steps`` optimises a command per step.
        move_steps: The steps of the horizon in which the arms move (``None``: all H); over the
            remaining H - move_steps steps the plan stops the arms (zero commands), so that the cost
            sees where the cable settles: "move, then stop".
        terminal_weight: Extra weight on the last predicted shape's RMSE (the shape the plan ends on).
        velocity_weight: Weight on the RMS node displacement of the last predicted step, metres per
            step (the swing a plan leaves in the cable).
        rest_speed: Offset-free prediction at rest, m/s (RMS node speed; 0: off). Where the measured
            cable moves slower than this, its free response is taken to be rest: each candidate's
            predicted trajectory is corrected by what the model predicts with the arms stopped
            (that prediction minus the newest state), weighted by 1 - speed / ``rest_speed``. A
            model's drift at rest is its bias, not the cable's motion; left in, the plan works
            against a drift that never comes and settles off target.
        integral_gain: Integral action on the settled error, per step (0: off). While the measured
            cable moves slower than ``integral_speed``, this fraction of its remaining error to the
            target is added to the shape the plan aims at (up to ``integral_limit`` RMS), so that
            a model biased near the target still settles the cable on it (``last_cost`` is then
            the cost to the aim: the target plus the accumulated error).
        integral_speed: m/s, RMS node speed below which the error is integrated.
        integral_limit: Metres, the largest RMS shift of the aim.
        step_budget_ms: Real time: DE ends each step within this many milliseconds, running as many
            of its G generations as fit (an anytime solver: the best plan so far; at least the
            initial population). ``None``: all G generations, whatever they take (reproducible
            on any machine; with a budget, a slower or busier machine plans with fewer).
        warm_start: Seed DE with the previous step's solution.
        de: Differential evolution settings.
        seed: Seed of DE's random generator (>= 0).
    """

    horizon: int = 5
    command_bound: float = DEFAULT_COMMAND_BOUND
    stretch_ratio: float = D_L_RATIO
    stretch_penalty: float = 1.0
    blocks: int = 1
    move_steps: int | None = None
    terminal_weight: float = 0.0
    velocity_weight: float = 0.0
    rest_speed: float = 0.0
    integral_gain: float = 0.0
    integral_speed: float = 0.02
    integral_limit: float = 0.03
    step_budget_ms: float | None = None
    warm_start: bool = True
    de: DEConfig = field(default_factory=DEConfig)
    seed: int = 0

    def __post_init__(self) -> None:
        if not 1 <= self.horizon <= MAX_HORIZON:
            raise ConfigError(f"horizon must be in 1..{MAX_HORIZON} steps, got {self.horizon}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ConfigError(f"seed must be an integer >= 0, got {self.seed!r}")
        if not 0 < self.command_bound <= np.pi:
            raise ConfigError(f"command_bound must be in (0, pi], got {self.command_bound}")
        if self.stretch_penalty < 0 or not 0 < self.stretch_ratio <= 1:
            raise ConfigError("stretch_penalty must be >= 0 and stretch_ratio in (0, 1]")
        if self.move_steps is not None and not 1 <= self.move_steps <= self.horizon:
            raise ConfigError(f"move_steps must be in 1..horizon ({self.horizon}), got {self.move_steps}")
        if not 1 <= self.blocks <= self.moving:
            raise ConfigError(f"blocks must be in 1..{self.moving} (the steps the arms move), got {self.blocks}")
        if not (0 <= self.terminal_weight < np.inf and 0 <= self.velocity_weight < np.inf):
            raise ConfigError("terminal_weight and velocity_weight must be finite and >= 0")
        if not 0 <= self.rest_speed < np.inf:
            raise ConfigError(f"rest_speed must be finite and >= 0 m/s, got {self.rest_speed}")
        if not (0 <= self.integral_gain <= 1 and 0 < self.integral_speed < np.inf
                and 0 <= self.integral_limit < np.inf):
            raise ConfigError("integral_gain must be in [0, 1], integral_speed > 0 and integral_limit >= 0, got "
                              f"{self.integral_gain}, {self.integral_speed} and {self.integral_limit}")
        if self.step_budget_ms is not None and not 0 < self.step_budget_ms < np.inf:
            raise ConfigError(f"step_budget_ms must be a positive number of milliseconds, got {self.step_budget_ms}")
        if self.velocity_weight and self.horizon < 2:
            raise ConfigError("velocity_weight needs a horizon of at least 2 steps")

    @property
    def moving(self) -> int:
        """The steps of the horizon in which the plan moves the arms."""
        return self.horizon if self.move_steps is None else self.move_steps

    @property
    def block_of_step(self) -> np.ndarray:
        """(moving,) the block whose command each moving step applies."""
        return np.repeat(np.arange(self.blocks), [len(b) for b in np.array_split(np.arange(self.moving), self.blocks)])


# The paper's controller (section IV-A): H = 5 (0.25 s at 20 Hz), one command held over it, P 32, G 10.
PAPER_MPC = MPCConfig()
# The default controller's plan, "move, then stop": one command for 4 steps (0.2 s at 20 Hz), then
# the arms stopped for 12 (0.6 s, about one period of the cable's swing at 1.6 Hz), the last predicted
# shape weighted 4 times more: a plan is judged by where the cable settles, not by where it swings
# through. P 16 and G 6 keep the arithmetic of a step near the paper's (7 x 16 x 16 = 1792 candidate
# steps against 11 x 32 x 5 = 1760). Chosen by ``dloshape.experiments.hold_study`` (docs/control.md).
HOLD_MPC = MPCConfig(horizon=16, move_steps=4, terminal_weight=4.0, de=DEConfig(population=16, generations=6))
MPC_PRESETS = {"hold": HOLD_MPC, "paper": PAPER_MPC}


@dataclass(frozen=True)
class ExactCheck:
    """The exact model behind an approximate predictor, and the approximation's error bounds.

    Attributes:
        predict: The exact (fp32) predictor of the same model.
        cost_error: Bound on the approximate cost's error, in the cost's units (metres of RMSE
            summed over the horizon).
        span_error: Bound on the predicted span's error, as a fraction of d_L: a candidate whose
            span is this close to d_L may have the stretch penalty wrong, and is bounded by it.

    The defaults are the bfloat16 kernel's, for the bundled model at H = 5, as ``dloshape bench
    decisions`` measures them on another dataset than its check (``cost_error_bf16``,
    ``span_error_bf16``): ``cost_error`` the 90th percentile of one cost's error, ``span_error``
    above the largest span error seen. The figures are in ``docs/results/bench-decisions.md``, the
    reasoning in ``docs/control.md`` ("MPC speed"). They are measured, not proved: where a cost is
    further off, DE may still take another path than fp32's. Another model, horizon or cable has
    other errors (``bench decisions --checkpoint``).
    """

    predict: Predictor
    cost_error: float = 3.2e-4
    span_error: float = 2e-3

    def __post_init__(self) -> None:
        if not (0 <= self.cost_error < np.inf and 0 <= self.span_error < np.inf):
            raise ConfigError(f"error bounds must be finite and >= 0, got cost_error {self.cost_error} and "
                              f"span_error {self.span_error}")


class MPC:
    """DE-based MPC for one target shape.

    Args:
        predict: The batched model callable (in the model's node count).
        history: M, the model's history length.
        target: (N_cost, 3) desired node positions X_d.
        stretch_threshold: d_L in metres.
        config: MPC settings.
        to_cost_nodes: Optional (N_cost, N_model) matrix mapping predicted nodes to the target's
            node count (interpolation); ``None`` when they are the same.
        device: Where the rollouts run (``cpu``, ``cuda``, ``cuda:N``); the predictor's model must
            be there too. Costs come back to the CPU for the optimiser.
        dtype: The float type of the states, commands and costs handed to the predictor.
        check: Where ``predict`` approximates an exact model: that model and the error bounds, so
            that comparisons within the bounds are settled exactly (``last_exact_evaluations``
            counts the candidates scored again in the last step).
        control_period: Seconds per step (the measured speed of ``config.rest_speed``).
        max_command_step: rad/s: the command applied now stays this close to the one applied last
            (``past_commands[-1]``; with M = 1, the MPC's own last command), per joint: the first
            block's box is narrowed to it, and the plan is predicted as the rate limit would apply
            it (its stop and its block changes ramp at this rate; ``None``: only |U| <= epsilon).
    """

    def __init__(self, predict: Predictor, history: int, target: np.ndarray, stretch_threshold: float,
                 config: MPCConfig | None = None, to_cost_nodes: np.ndarray | None = None,
                 device: str | torch.device = "cpu", dtype: torch.dtype = torch.float32,
                 check: ExactCheck | None = None, control_period: float = 0.05,
                 max_command_step: float | None = None):
        from dloshape.runtime import check_device

        self.predict = predict
        self.history = history
        self.config = config or MPCConfig()
        self.device = check_device(device)
        if not dtype.is_floating_point:
            raise ConfigError(f"dtype must be a floating-point torch dtype, got {dtype}")
        self.dtype = dtype
        self.target = torch.as_tensor(np.asarray(target, dtype=np.float64), dtype=dtype, device=self.device)
        if self.target.dim() != 2 or self.target.shape[1] != 3:
            raise ConfigError(f"target must be an (n, 3) array of node positions, got {tuple(self.target.shape)}")
        if not torch.isfinite(self.target).all():
            raise ConfigError("target contains NaN or inf")
        self.stretch_threshold = stretch_threshold
        self.to_cost = (None if to_cost_nodes is None
                        else torch.as_tensor(to_cost_nodes, dtype=dtype, device=self.device))
        if self.to_cost is not None and (self.to_cost.dim() != 2 or self.to_cost.shape[0] != self.target.shape[0]):
            raise ConfigError(f"to_cost_nodes must be a ({self.target.shape[0]}, n_model) matrix for a target of "
                              f"{self.target.shape[0]} nodes, got {tuple(self.to_cost.shape)}")
        # the same in NumPy, for predictions that come as arrays (see _predict)
        self._target_np = self.target.detach().cpu().float().numpy()
        self._goal = self._target_np.astype(np.float64)  # the target itself: self.target is the aim (integral_gain)
        self._aim_shift = np.zeros_like(self._goal)
        self._to_cost_np = None if self.to_cost is None else self.to_cost.detach().cpu().float().numpy()
        self.check = check
        self.last_exact_evaluations = 0
        self.rng = np.random.default_rng(self.config.seed)
        self._block_of_step = self.config.block_of_step  # once: _commands runs every DE generation
        self._previous: np.ndarray | None = None
        self.last_solve_ms = 0.0
        self.last_cost = float("nan")
        self.control_period = control_period
        if max_command_step is not None and not 0 < max_command_step < np.inf:
            raise ConfigError(f"max_command_step must be a positive number of rad/s, got {max_command_step}")
        self.max_command_step = max_command_step
        self._last_command = np.zeros(N_JOINTS)  # the command applied before this step (with max_command_step)
        # per step: the rest weight, and each predictor's correction (H, N_model, D) (see rest_speed)
        self._rest_weight = 0.0
        self._rest: dict[int, np.ndarray] = {}
        self.last_generations = 0  # DE generations the last step ran (fewer than G where a budget ended it)

    def _integrate(self, positions: np.ndarray) -> None:
        """Add ``integral_gain`` x the remaining error of ``positions`` (N_model, 3) to the aim."""
        nodes = positions if self._to_cost_np is None else self._to_cost_np.astype(np.float64) @ positions
        shift = self._aim_shift + self.config.integral_gain * (self._goal - nodes)
        rms = float(np.sqrt((shift ** 2).sum(-1).mean()))
        if rms > self.config.integral_limit:
            shift *= self.config.integral_limit / rms
        self._aim_shift = shift
        self._target_np = (self._goal + shift).astype(np.float32)
        self.target = torch.as_tensor(self._goal + shift, dtype=self.dtype, device=self.device)

    @property
    def last_decision(self) -> np.ndarray:
        """The whole decision vector (dim,) the last ``step`` chose (its first command was applied)."""
        if self._previous is None:
            raise ConfigError("no decision yet: call step first")
        return self._previous

    @property
    def dim(self) -> int:
        return N_JOINTS * self.config.blocks

    def _commands(self, x: np.ndarray) -> np.ndarray:
        """The command sequences (P, H, A) of decision vectors ``x (P, dim)`` (a view where one
        command is held over the whole horizon: repeated by broadcasting)."""
        c = self.config
        p, h = x.shape[0], c.horizon
        blocks = x.reshape(p, c.blocks, N_JOINTS)
        if c.moving == h and c.blocks in (1, h):
            return np.broadcast_to(blocks, (p, h, N_JOINTS))
        out = np.zeros((p, h, N_JOINTS), dtype=x.dtype)
        out[:, :c.moving] = blocks[:, self._block_of_step]
        if self.max_command_step is not None:  # the plan as the rate limit applies it: stops and block changes ramp
            step = self.max_command_step
            out[:, 0] = np.clip(out[:, 0], self._last_command - step, self._last_command + step)
            for k in range(1, h):
                out[:, k] = np.clip(out[:, k], out[:, k - 1] - step, out[:, k - 1] + step)
        return out

    def _sequences(self, x: np.ndarray) -> torch.Tensor:
        """``_commands(x)`` as a tensor on the MPC's device."""
        return torch.as_tensor(np.array(self._commands(x)), dtype=self.dtype, device=self.device)  # (a writable copy)

    def evaluate(self, states: torch.Tensor, past_commands: torch.Tensor, candidates: np.ndarray,
                 predict: Predictor | None = None) -> np.ndarray:
        """Costs (P,) of candidate decision vectors ``(P, dim)`` (by ``predict``, default the MPC's),
        from ``states (1, M, N_model, D)`` and ``past_commands (1, M - 1, 12)`` as tensors on the
        MPC's device: what :meth:`step` scores."""
        return self.costs_and_spans(states, past_commands, candidates, predict)[0]

    def costs_and_spans(self, states: torch.Tensor, past_commands: torch.Tensor, candidates: np.ndarray,
                        predict: Predictor | None = None) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`evaluate`'s costs (P,), and each candidate's predicted end-to-end spans (P, H),
        metres (what the stretch penalty compares with d_L)."""
        return self._cost_and_span(self._corrected(predict or self.predict, states, past_commands, candidates))

    def trajectories(self, states: np.ndarray, past_commands: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        """The predicted trajectories (P, H, N_model, D) of decision vectors ``candidates (P, dim)``
        from ``states (M, N_model, D)`` and ``past_commands (M - 1, 12)``, as :meth:`step` scores
        them (before ``rest_speed``'s correction), as a NumPy array."""
        s = torch.as_tensor(np.asarray(states, dtype=np.float64), dtype=self.dtype, device=self.device)[None]
        u = torch.as_tensor(np.asarray(past_commands, dtype=np.float64).reshape(self.history - 1, N_JOINTS),
                            dtype=self.dtype, device=self.device)[None]
        preds = self._predict(self.predict, s, u, np.asarray(candidates, dtype=float).reshape(-1, self.dim))
        return preds if isinstance(preds, np.ndarray) else preds.detach().cpu().numpy()

    def _corrected(self, predict: Predictor, states: torch.Tensor, past_commands: torch.Tensor,
                   candidates: np.ndarray) -> torch.Tensor | np.ndarray:
        """``_predict``, less the model's drift at rest where the cable is at rest (``rest_speed``)."""
        preds = self._predict(predict, states, past_commands, candidates)
        if self._rest_weight == 0.0:
            return preds
        key = id(predict)
        if key not in self._rest:  # once per step and predictor: the plan that stops the arms now
            stopped = self._predict(predict, states, past_commands, np.zeros((1, self.dim)))
            stopped = stopped if isinstance(stopped, np.ndarray) else stopped.detach().cpu().numpy()
            newest = states[0, -1].detach().cpu().numpy()
            self._rest[key] = (self._rest_weight * (stopped[0] - newest)).astype(np.float32)
        if isinstance(preds, np.ndarray):
            return preds - self._rest[key]
        return preds - torch.as_tensor(self._rest[key], dtype=preds.dtype, device=preds.device)

    def _predict(self, predict: Predictor, states: torch.Tensor, past_commands: torch.Tensor,
                 candidates: np.ndarray) -> torch.Tensor | np.ndarray:
        """The candidates' predicted trajectories (P, H, N_model, D): a NumPy array where ``predict``
        rolls a population out from NumPy (``rollout_population``, the native fast path), else a
        tensor on the MPC's device."""
        h, p = self.config.horizon, candidates.shape[0]
        population = getattr(predict, "rollout_population", None)
        if (population is not None and states.device.type == "cpu" and states.dtype == torch.float32
                and states.shape[0] == past_commands.shape[0] == 1):  # one history for the population
            preds = population(states.numpy()[0], past_commands.numpy()[0], self._commands(candidates), h)
            if preds is not None:
                return preds
        cmds = torch.cat([past_commands.expand(p, -1, -1), self._sequences(candidates)], dim=1)  # (P, M - 1 + H, A)
        with torch.no_grad():
            return rollout(predict, states.expand(p, -1, -1, -1), cmds, h)

    def _bounded(self, check: ExactCheck, states: torch.Tensor, past_commands: torch.Tensor,
                 candidates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Approximate costs (P,) and bounds on their errors: ``check.cost_error``, plus the stretch
        penalty where a predicted span is within ``check.span_error`` of d_L."""
        cost, span = self.costs_and_spans(states, past_commands, candidates)
        near = (np.abs(span - self.stretch_threshold) <= check.span_error * self.stretch_threshold).any(-1)
        return cost, np.where(near, check.cost_error + self.config.stretch_penalty, check.cost_error)

    def _cost_and_span(self, preds: torch.Tensor | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Costs (P,) of predicted trajectories (P, H, N_model, D), and their end spans (P, H)
        (float64 and float32 NumPy arrays; the cost is computed in the predictions' library)."""
        if isinstance(preds, np.ndarray):
            nodes = preds if self._to_cost_np is None else np.einsum("cn,phnd->phcd", self._to_cost_np, preds[..., :3])
            span = end_span(nodes)
            cost = mpc_cost(nodes, self._target_np, self.stretch_threshold, self.config.stretch_penalty, span)
            if self._settles:
                cost = cost + settle_cost(nodes, self._target_np, self.config.terminal_weight,
                                          self.config.velocity_weight)
            return cost.astype(float), span
        if self.to_cost is not None:
            preds = torch.einsum("cn,phnd->phcd", self.to_cost, preds[..., :3])
        span_t = end_span(preds)
        cost_t = mpc_cost(preds, self.target, self.stretch_threshold, self.config.stretch_penalty, span_t)
        if self._settles:
            cost_t = cost_t + settle_cost(preds, self.target, self.config.terminal_weight, self.config.velocity_weight)
        return cost_t.detach().cpu().numpy().astype(float), span_t.detach().cpu().numpy()

    @property
    def _settles(self) -> bool:
        return bool(self.config.terminal_weight or self.config.velocity_weight)

    def step(self, states: np.ndarray, past_commands: np.ndarray) -> np.ndarray:
        """The command U_t (12,) to apply now.

        Args:
            states: (M, N, D) the last M measured states (in the model's node count), oldest first.
            past_commands: (M - 1, 12) the commands applied after the first M - 1 of them.
        """
        started = time.perf_counter()  # the budget counts the whole step
        m = self.history
        s = torch.as_tensor(np.asarray(states, dtype=np.float64), dtype=self.dtype, device=self.device)[None]
        u = torch.as_tensor(np.asarray(past_commands, dtype=np.float64).reshape(m - 1, N_JOINTS), dtype=self.dtype,
                            device=self.device)[None]
        if s.shape[1] != m:
            raise ConfigError(f"MPC needs the last {m} states, got {s.shape[1]}")
        nodes = self.target.shape[0] if self.to_cost is None else self.to_cost.shape[1]
        if s.dim() != 4 or s.shape[2] != nodes:
            raise ConfigError(f"MPC states must have {nodes} nodes (the "
                              f"{'target' if self.to_cost is None else 'model, as to_cost_nodes maps them'}), "
                              f"got states of shape {tuple(s.shape[1:])}")
        if not torch.isfinite(s).all():
            raise ConfigError("observation contains NaN or inf")
        self._rest.clear()
        self._rest_weight = 0.0
        c = self.config
        if (c.rest_speed > 0 or c.integral_gain > 0) and m >= 2:
            d = (s[0, -1, :, :3] - s[0, -2, :, :3]).double()
            speed = float((d * d).sum(-1).mean() ** 0.5) / self.control_period
            if c.rest_speed > 0:
                self._rest_weight = max(0.0, 1.0 - speed / c.rest_speed)
            if c.integral_gain > 0 and speed < c.integral_speed:
                self._integrate(np.asarray(states, dtype=np.float64)[-1, :, :3])
        bound = self.config.command_bound
        lower, upper = np.full(self.dim, -bound), np.full(self.dim, bound)
        if self.max_command_step is not None:  # the first block starts within the step of the last command
            last = (np.asarray(past_commands, dtype=float).reshape(m - 1, N_JOINTS)[-1] if m > 1
                    else (self._previous[:N_JOINTS] if self._previous is not None else np.zeros(N_JOINTS)))
            self._last_command = last
            lower[:N_JOINTS] = np.clip(last - self.max_command_step, -bound, bound)
            upper[:N_JOINTS] = np.clip(last + self.max_command_step, -bound, bound)
        initial = None
        if self.config.warm_start and self._previous is not None:
            prev = self._previous
            if self.config.blocks > 1 and self.config.blocks == self.config.moving:
                # a command per step: shift the sequence by one step, repeat the last command
                seq = prev.reshape(self.config.blocks, N_JOINTS)
                prev = np.concatenate([seq[1:], seq[-1:]]).ravel()
            initial = np.stack([prev, np.zeros(self.dim)])
        else:
            initial = np.zeros((1, self.dim))
        budget = self.config.step_budget_ms
        deadline = None if budget is None else started + budget / 1000
        check = self.check
        if check is None:
            result = differential_evolution(lambda x: self.evaluate(s, u, x), lower, upper, self.config.de, self.rng,
                                            initial, deadline=deadline)
        else:
            result = differential_evolution(lambda x: self._bounded(check, s, u, x), lower, upper, self.config.de,
                                            self.rng, initial, exact=lambda x: self.evaluate(s, u, x, check.predict),
                                            deadline=deadline)
        self.last_generations = len(result.history) - 1
        self.last_exact_evaluations = result.exact_evaluations
        self.last_solve_ms = 1000 * (time.perf_counter() - started)
        self.last_cost = result.cost
        self._previous = result.x
        return result.x[:N_JOINTS].copy()
