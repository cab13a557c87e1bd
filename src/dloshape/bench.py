"""Benchmarks behind ``dloshape bench``: each returns a JSON-ready dict of figures."""

from __future__ import annotations

import os
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from dloshape.core import end_node_span
from dloshape.errors import ConfigError
from dloshape.runtime import one_core, torch_threads

if TYPE_CHECKING:
    from pathlib import Path

    from dloshape.control.mpc import MPCConfig
    from dloshape.models import ModelSpec
    from dloshape.train import TrainConfig

__all__ = ["bench_collect", "bench_decisions", "bench_model", "bench_mpc", "bench_sim", "bench_train"]

# ``bench train``'s defaults: the epochs it times and the episodes of the dataset it collects without
# one given; and the horizons it scores the trained model at (those its episodes are long enough for).
TRAIN_EPOCHS, TRAIN_EPISODES = 3, 40
TRAIN_HORIZONS = (1, 5, 10)

# The decision study's parts moved to dloshape.experiments.decisions; the old names still import from here.
_STUDY = ("approximation_errors", "decision_gaps", "decision_states", "decisions", "gap_summary")


def __getattr__(name: str) -> Any:
    if name in _STUDY:
        from dloshape.experiments import decisions

        return getattr(decisions, name)
    raise AttributeError(f"module 'dloshape.bench' has no attribute {name!r}")


def _at_least(name: str, value: int, lowest: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < lowest:
        raise ConfigError(f"{name} must be an integer >= {lowest}, got {value!r}")


def bench_sim(cable: str = "original", steps: int = 600, seed: int = 0, hold: int = 5,
              speed_fraction: float = 0.3) -> dict[str, Any]:
    """Time the full cell under random joint-velocity commands on one core (the affinity is restored after).

    Commands are uniform in ``+-speed_fraction * max_joint_speed`` per joint, held for ``hold``
    control periods; an episode that ends in a failure status is reset (reset time excluded).
    """
    _at_least("steps", steps, 1)
    with one_core() as core:
        return _bench_sim(cable, steps, seed, hold, speed_fraction, core)


def _bench_sim(cable: str, steps: int, seed: int, hold: int, speed_fraction: float, core: int | None) -> dict[str, Any]:
    from dloshape.errors import SimulationDivergedError
    from dloshape.sim import DualArmCableEnv

    env = DualArmCableEnv(cable, seed=seed)
    rng = np.random.default_rng(seed)
    vmax = env.config.max_joint_speed * speed_fraction
    env.reset(perturb=1.0)
    elapsed = 0.0
    resets = 0
    u = np.zeros(12)
    for k in range(steps):
        if k % hold == 0:
            u = rng.uniform(-vmax, vmax, 12)
        start = time.perf_counter()
        try:
            obs = env.step(u)
            failed = not obs.status.ok
        except SimulationDivergedError:
            failed = True
        elapsed += time.perf_counter() - start
        if failed:
            env.reset(perturb=1.0)
            resets += 1
    simulated = steps * env.config.control_period
    return {
        "real_time_factor": simulated / elapsed,
        "steps_per_second": steps / elapsed,
        "physics_steps_per_second": steps * env.substeps / elapsed,
        "control_period_s": env.config.control_period,
        "timestep_s": float(env.model.opt.timestep),
        "steps": steps,
        "resets": resets,
        "cable": cable,
        "core": core,
    }


def bench_collect(episodes: int = 100, workers: int = 2, cable: str = "original", seed: int = 0) -> dict[str, Any]:
    """Time ``collect`` (9 s episodes at 20 fps) into a temporary file; project to the paper's 1000."""
    import resource
    import tempfile
    from pathlib import Path

    from dloshape.data.collect import CollectConfig, collect
    from dloshape.sim import CABLES

    config = CollectConfig(cable=CABLES[cable], episodes=episodes, seed=seed)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.h5"
        start = time.perf_counter()
        collect(config, out, workers=workers, progress=False)
        seconds = time.perf_counter() - start
        size = out.stat().st_size
    kib = 1024.0
    return {
        "episodes": episodes,
        "workers": workers,
        "seconds": seconds,
        "episodes_per_second": episodes / seconds,
        "projected_seconds_1000": 1000 * seconds / episodes,
        "file_mb": size / kib**2,
        "peak_rss_parent_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / kib,
        "peak_rss_largest_worker_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / kib,
    }


def bench_model(history: int = 5, nodes: int = 24, state: str = "pos", repeats: int = 500,
                threads: int = 1) -> dict[str, Any]:
    """Time the time-series model at batch 1 and 32: eager PyTorch against the fast path, same weights.

    ``latency_ms`` / ``speedup`` compare both on ``threads`` threads (default one). Where the machine
    has two cores, batch 1 is also timed on two: ``fast_2threads`` runs the native kernel's two
    directions on two cores, and ``speedup_2threads`` divides eager's better time (one or two torch
    threads) by it. Where the kernel runs bfloat16 here (AMX or AVX512-BF16), that path is timed too
    (``fast_bf16``, ``speedup_bf16``; its error against fp32 is bfloat16's, ``max_abs_diff_bf16``).

    ``path`` names the instruction-set path the default (fp32) fast path ran and ``bf16_path`` the
    bfloat16 one (``fast.path_name``: amx, avx512-bf16, avx512, avx2, generic, eager); ``paths`` times
    every path of the kernel this CPU can run (``fast.kernel_paths``, each built for its instruction
    set alone), one thread, side by side in this run against the same ``eager`` figures, with each
    one's largest difference from the eager model. PyTorch's thread count is restored after.
    """
    _at_least("repeats", repeats, 1)
    with torch_threads(threads):
        return _bench_model(history, nodes, state, repeats, threads)


def _bench_model(history: int, nodes: int, state: str, repeats: int, threads: int) -> dict[str, Any]:
    import torch

    from dloshape.evaluate import latency_ms
    from dloshape.models import ModelSpec, build_model
    from dloshape.models.base import N_COMMANDS
    from dloshape.models.fast import FastTimeSeries, bf16_kernel, kernel_paths, path_name

    torch.manual_seed(0)
    model = build_model(ModelSpec("timeseries", state, history, nodes)).eval()
    fast = FastTimeSeries(model)
    two = FastTimeSeries(model, threads=2) if fast.backend == "native" and (os.cpu_count() or 1) >= 2 else None
    result: dict[str, Any] = {"model": "timeseries", "state": state, "history": history, "nodes": nodes,
                              "threads": threads, "backend": fast.backend, "path": path_name(fast)}
    bf16 = FastTimeSeries(model, precision="bf16") if bf16_kernel() in ("amx", "avx512-bf16") else None
    if bf16 is not None:
        result["bf16_path"] = path_name(bf16)
    forced = {name: FastTimeSeries(model, precision=precision, isa=isa)
              for name, (isa, precision) in kernel_paths().items()}
    paths: dict[str, dict[str, float]] = {name: {} for name in ("eager", *forced)}
    worst = worst_bf16 = 0.0
    for batch in (1, 32):
        states = torch.randn(batch, history, nodes, model.spec.dim) * 0.1
        commands = torch.randn(batch, history, N_COMMANDS) * 0.1
        with torch.inference_mode():
            for candidate in (fast, two) if batch == 1 and two is not None else (fast,):
                worst = max(worst, float((candidate(states, commands) - model(states, commands)).abs().max()))

        def eager(s: torch.Tensor, u: torch.Tensor, b: int = batch) -> torch.Tensor:
            return model(s.expand(b, *s.shape[1:]), u.expand(b, *u.shape[1:]))

        def quick(s: torch.Tensor, u: torch.Tensor, b: int = batch, f: Any = fast) -> torch.Tensor:
            return f(s.expand(b, *s.shape[1:]).contiguous(), u.expand(b, *u.shape[1:]).contiguous())

        eager_ms = latency_ms(model, repeats=repeats, fn=eager)
        fast_ms = latency_ms(model, repeats=repeats, fn=quick)
        key = "" if batch == 1 else f"_batch{batch}"
        result[f"latency_ms{key}"] = {"eager": eager_ms, "fast": fast_ms}
        result[f"speedup{key}"] = eager_ms / fast_ms
        paths["eager"][f"latency_ms{key}"] = eager_ms
        for name, predictor in forced.items():
            with torch.inference_mode():
                diff = float((predictor(states, commands) - model(states, commands)).abs().max())
            ms = latency_ms(model, repeats=repeats, fn=lambda s, u, f=predictor: quick(s, u, f=f))
            row = paths[name]
            row.update({f"latency_ms{key}": ms, f"speedup{key}": eager_ms / ms,
                        "max_abs_diff": max(row.get("max_abs_diff", 0.0), diff)})
        if bf16 is not None:
            with torch.inference_mode():
                worst_bf16 = max(worst_bf16, float((bf16(states, commands) - model(states, commands)).abs().max()))
            bf16_ms = latency_ms(model, repeats=repeats, fn=lambda s, u: quick(s, u, f=bf16))
            result[f"latency_ms{key}"]["fast_bf16"] = bf16_ms
            result[f"speedup_bf16{key}"] = eager_ms / bf16_ms
        if batch == 1 and two is not None:
            with torch_threads(2):
                eager2_ms = latency_ms(model, repeats=repeats, fn=eager)
            fast2_ms = latency_ms(model, repeats=repeats, fn=lambda s, u: quick(s, u, f=two))
            result["latency_ms"].update(eager_2threads=eager2_ms, fast_2threads=fast2_ms)
            result["speedup_2threads"] = min(eager_ms, eager2_ms) / fast2_ms
    result["max_abs_diff"] = worst
    if bf16 is not None:
        result["max_abs_diff_bf16"] = worst_bf16
    result["paths"] = paths
    return result


def bench_mpc(steps: int = 5, checkpoint: str | None = None, threads: int = 0, *,
              mpc: MPCConfig | None = None, spec: ModelSpec | None = None) -> dict[str, Any]:
    """One MPC step (default settings: P = 32, G = 10, H = 5), against the baselines a user would write.

    All in this process, on the same observation and seed, in ``steps`` rounds; in each, every
    controller runs a block of steps back to back (medians over all rounds):

    - ``default``: what ``dloshape control`` runs without ``--method``
      (:data:`~dloshape.control.loop.DEFAULT_METHOD`) and its settings, timed on the simulated
      cell's own closed loop: ``method``, ``step_ms`` (its decision per control step, median),
      ``solver``, ``horizon`` (``None`` where it plans none), ``control_period_ms`` and
      ``fits_control_period``. Where the default is the MPC, these are ``mpc_step_ms``'s;
    - ``mpc_step_ms``: the package's MPC as ``dloshape control --method mpc`` runs it (``precision auto``:
      where the CPU has AMX, ``bf16-checked``: the AMX bfloat16 kernel, DE's close comparisons
      settled by the fp32 kernel; else the fp32 fast path; two threads where there are two cores);
      ``precision`` says which, ``exact_evaluations_per_step`` counts the candidates it scored again
      in fp32 per step;
    - ``mpc_step_ms_bf16``: where the default is bf16-checked, the same without the check
      (``precision bf16``);
    - ``mpc_step_ms_fp32``: the same forced to fp32 (the exact fast path);
    - ``mpc_step_ms_bf16_onednn``: the same on PyTorch's oneDNN bfloat16 kernels (where the CPU has them);
    - ``batched_eager_ms``: a plain eager-PyTorch DE-MPC, the whole population rolled out as one
      batch, PyTorch's default threads: what a user would write first;
    - ``per_candidate_ms``: the textbook objective, each candidate rolled out alone at batch 1 (as
      ``scipy.optimize.differential_evolution`` does with a non-vectorised objective);
    - ``mpc_step_ms_{1,2}thread_shared_prefix`` and ``..._unshared``: the default on one thread (a
      campaign's worker) and on the default's threads, with the shared-history saving on and off
      (``FastTimeSeries.share_prefix``: the candidates' common history computed once, or for each
      of them); ``shared_prefix_saving_{1,2}thread`` the share of a step it saves.

    - ``paths``: every path of the kernel this CPU can run (``fast.kernel_paths``: amx, avx512-bf16,
      avx512, avx2; each built for its instruction set alone), run as the default runs its own (a
      bfloat16 path checked by the same build's fp32 kernel), on the default's threads, beside
      ``eager`` (``batched_eager_ms``): each one's ``mpc_step_ms`` and ``speedup``, in the same rounds.

    ``path`` names the instruction-set path the default ran (``fast.path_name``).
    ``speedup`` (and ``speedup_bf16``, ``speedup_fp32``) is against ``batched_eager_ms``;
    ``max_command_diff`` compares the fp32 fast path's and the baselines' commands (the same
    decisions); ``cost_gap`` (and ``cost_gap_bf16``) the fp32-evaluated cost of the path's first
    command against fp32's (relative; 0 where the default is fp32). PyTorch's thread count is
    restored after.

    ``mpc`` (default: what ``dloshape control`` runs, ``TrialConfig().mpc``) and ``spec`` (the model
    without a checkpoint, default a fresh time-series model of the original cable, M = 5) set a
    smaller problem, for a test.
    """
    _at_least("steps", steps, 1)
    with torch_threads(threads):
        return _bench_mpc(steps, checkpoint, mpc, spec)


def _bench_mpc(steps: int, checkpoint: str | None, mpc: MPCConfig | None, spec: ModelSpec | None) -> dict[str, Any]:
    import torch

    from dloshape.control.loop import TrialConfig
    from dloshape.control.mpc import MPC, ExactCheck
    from dloshape.experiments.targets import make_target, start_trial
    from dloshape.models import ModelSpec, build_model, load_model
    from dloshape.models.base import N_COMMANDS
    from dloshape.models.checkpoint import check_pairing, model_fps
    from dloshape.models.fast import (
        BF16Predictor,
        EagerPredictor,
        FastTimeSeries,
        bf16_kernel,
        bf16_supported,
        kernel_paths,
        make_fast,
        path_name,
        resolve_precision,
    )
    from dloshape.sim import CABLES, DualArmCableEnv

    torch.manual_seed(0)
    model = load_model(checkpoint) if checkpoint else build_model(spec or ModelSpec("timeseries", "pos", 5, 24)).eval()
    m = model.spec.history
    env = DualArmCableEnv(CABLES["original"])
    if checkpoint:  # the cell's rate and nodes, and the positions-only history below, must be the model's
        check_pairing(str(checkpoint), model.spec, model_fps(model), against="bench mpc's cell (the original cable)",
                      nodes=env.n_nodes, state="pos", data_fps=1 / env.control_period,
                      nodes_hint=f"bench mpc times a model of the original cable's {env.n_nodes} nodes")
    obs = start_trial(env, 0)
    target = make_target(CABLES["original"], 0).positions
    states = np.repeat(obs.positions[None], m, axis=0)
    past = np.zeros((m - 1, N_COMMANDS))
    config = mpc or TrialConfig().mpc  # the MPC `dloshape control` runs by default
    threshold = config.stretch_ratio * end_node_span(env.cable)
    default_threads = torch.get_num_threads()
    fast_threads = 2 if default_threads >= 2 else 1

    def one_by_one(s: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """The textbook objective's model: each candidate alone, at batch 1."""
        with torch.no_grad():
            return torch.cat([model(s[i:i + 1], u[i:i + 1]) for i in range(s.shape[0])])

    precision = resolve_precision(model, TrialConfig().precision)  # what `dloshape control` runs
    checked = precision == "bf16-checked"
    kernel = bf16_kernel() if precision != "fp32" else "none"

    def predictor_and_check(threads: int, share: bool = True) -> tuple[Any, ExactCheck | None]:
        """The default's predictor on ``threads``, and its fp32 referee where it is checked."""
        predictor = make_fast(model, threads=threads, precision=precision)
        referee = make_fast(model, threads=threads, precision="fp32") if checked else None
        for p in (predictor, referee):
            if isinstance(p, FastTimeSeries):
                p.share_prefix = share
        return predictor, None if referee is None else ExactCheck(referee)

    default, default_check = predictor_and_check(fast_threads)
    fast = make_fast(model, threads=fast_threads, precision="fp32")
    eager = EagerPredictor(model)
    # The fast kernel's two threads take both cores; torch's own (idle-spinning) pool would contend.
    quiet_torch = 1 if fast_threads == 2 else None
    default_pool = default_threads if isinstance(default, BF16Predictor) else quiet_torch
    # name -> (a fresh controller, torch's threads while it runs, warm-up steps)
    makers: dict[str, tuple[Any, int | None, int]] = {
        "default": (lambda: MPC(default, m, target, threshold, config, check=default_check), default_pool, 2),
        "fp32": (lambda: MPC(fast, m, target, threshold, config), quiet_torch, 2),
        "batched": (lambda: MPC(eager, m, target, threshold, config), default_threads, 2),
        "per_candidate": (lambda: MPC(one_by_one, m, target, threshold, config), default_threads, 1)}
    if checked:  # plain bf16: the default's rollouts without the fp32 check
        makers["bf16"] = (lambda: MPC(default, m, target, threshold, config), default_pool, 2)
    if isinstance(default, FastTimeSeries) and default.backend == "native":
        # the shared-history saving, on (the default) and off, on one thread and on the default's threads
        for threads in sorted({1, fast_threads}):
            for share in (True, False):
                predictor, check = predictor_and_check(threads, share)
                makers[f"{threads}thread{'' if share else '_unshared'}"] = (
                    lambda p=predictor, c=check: MPC(p, m, target, threshold, config, check=c), 1, 2)
    for name, (isa, kind) in kernel_paths().items():  # every kernel path, forced, as the default runs its own
        forced = FastTimeSeries(model, threads=fast_threads, precision=kind, isa=isa)
        referee = ExactCheck(FastTimeSeries(model, threads=fast_threads, isa=isa)) if kind == "bf16" else None
        makers[f"path {name}"] = (lambda p=forced, c=referee: MPC(p, m, target, threshold, config, check=c),
                                  quiet_torch, 2)
    if bf16_supported() and not isinstance(default, BF16Predictor):
        makers["onednn"] = (lambda: MPC(BF16Predictor(model), m, target, threshold, config), default_threads, 2)
    controllers = {}
    for name, (make, pool, warm) in makers.items():
        controller = make()
        with torch_threads(pool):
            for _ in range(warm):  # first-call costs, the second thread, caches
                controller.step(states, past)
        controllers[name] = make()  # a fresh controller: the same seed, no warm start from the warm-up
    # In rounds: each controller in turn runs a block of steps back to back (as a control loop runs
    # it; the per-candidate baseline one step, it takes seconds), so a machine whose speed drifts
    # (shared cores, clocks) moves every controller alike and the ratios hold where absolute times
    # do not. The first step of a block is not timed (caches, thread pools waking up).
    ms: dict[str, list[float]] = {name: [] for name in controllers}
    commands: dict[str, list[np.ndarray]] = {name: [] for name in controllers}
    exact: list[int] = []  # candidates the default scored again in fp32, per timed step
    for _ in range(steps):
        for name, controller in controllers.items():
            block = 1 if name == "per_candidate" else 4
            with torch_threads(makers[name][1]):
                for k in range(block):
                    commands[name].append(controller.step(states, past))
                    if k > 0 or block == 1:
                        ms[name].append(controller.last_solve_ms)
                        if name == "default":
                            exact.append(controller.last_exact_evaluations)
    med = {name: float(np.median(v)) for name, v in ms.items()}
    # the same decisions: every controller's k-th step (the per-candidate one has fewer)
    diff = max(float(np.abs(a - b).max()) for other in ("batched", "per_candidate")
               for a, b in zip(commands["fp32"], commands[other], strict=False))
    def gap(name: str) -> float:
        return _cost_gap(controllers["batched"], states, past, commands["fp32"][0], commands[name][0])

    result: dict[str, Any] = {
        "mpc_step_ms": med["default"], "precision": "fp32" if kernel == "none" else f"{precision} ({kernel})",
        "mpc_step_ms_fp32": med["fp32"], "batched_eager_ms": med["batched"], "per_candidate_ms": med["per_candidate"],
        "speedup": med["batched"] / med["default"], "speedup_fp32": med["batched"] / med["fp32"],
        "speedup_vs_per_candidate": med["per_candidate"] / med["default"], "max_command_diff": diff,
        "cost_gap": gap("default"), "exact_evaluations_per_step": float(np.mean(exact)),
        "population": config.de.population, "generations": config.de.generations, "horizon": config.horizon,
        "move_steps": config.moving, "blocks": config.blocks,
        "solver": f"DE/rand/1/bin, P {config.de.population}, G {config.de.generations}, warm-started",
        "control_period_ms": 1000 * env.control_period,
        "fits_control_period": med["default"] <= 1000 * env.control_period,
        "steps": steps, "threads": default_threads, "fast_threads": fast_threads, "path": path_name(default),
        "paths": {"eager": {"mpc_step_ms": med["batched"], "speedup": 1.0},
                  **{name.removeprefix("path "): {"mpc_step_ms": ms_, "speedup": med["batched"] / ms_}
                     for name, ms_ in med.items() if name.startswith("path ")}}}
    result["default"] = _default_controller(steps, result)
    if checked:
        result.update(mpc_step_ms_bf16=med["bf16"], speedup_bf16=med["batched"] / med["bf16"],
                      cost_gap_bf16=gap("bf16"))
    if "onednn" in med:
        result["mpc_step_ms_bf16_onednn"] = med["onednn"]
    for threads in (1, 2):
        if f"{threads}thread" in med:
            shared, unshared = med[f"{threads}thread"], med[f"{threads}thread_unshared"]
            result[f"mpc_step_ms_{threads}thread_shared_prefix"] = shared
            result[f"mpc_step_ms_{threads}thread_unshared"] = unshared
            result[f"shared_prefix_saving_{threads}thread"] = 1 - shared / unshared
    return result


def _default_controller(steps: int, mpc: dict[str, Any]) -> dict[str, Any]:
    """``bench mpc``'s ``default`` block: the default method's decision per control step."""
    from dloshape.control.loop import DEFAULT_METHOD, default_trial

    trial = default_trial()
    period_ms = mpc["control_period_ms"]
    if trial.method.controller == "mpc":
        return {"method": DEFAULT_METHOD, "step_ms": mpc["mpc_step_ms"], "solver": mpc["solver"],
                "horizon": mpc["horizon"], "control_period_ms": period_ms,
                "fits_control_period": mpc["fits_control_period"]}
    if trial.method.controller != "ends":
        raise ConfigError(f"bench mpc times the default method 'ends' or 'mpc', not {DEFAULT_METHOD!r}")
    from dloshape.control.ends import EndServo
    from dloshape.experiments.targets import make_target, start_trial
    from dloshape.sim import CABLES, DualArmCableEnv

    env = DualArmCableEnv(CABLES["original"])
    obs = start_trial(env, 0)
    servo = EndServo(env, make_target(CABLES["original"], 0).positions, obs.positions, trial.ends)
    times = []
    for _ in range(40 * steps):  # the closed loop: the servo's steps timed, the simulator's not
        start = time.perf_counter()
        u = servo.step(obs.positions, obs.velocities)
        times.append(1000 * (time.perf_counter() - start))
        obs = env.step(u)
    step_ms = float(np.median(times))
    return {"method": DEFAULT_METHOD, "step_ms": step_ms,
            "solver": "none: resolved rate on the arms' kinematics, look-then-move (dloshape.control.ends)",
            "horizon": None, "control_period_ms": period_ms, "fits_control_period": step_ms <= period_ms}


def bench_decisions(states: int = 200, checkpoint: str | None = None, episodes: int = 10, seed: int = 0,
                    threads: int = 1) -> dict[str, Any]:
    """Does the bfloat16 path keep the MPC's decisions? Over ``states`` states of a dataset.

    The dataset is ``episodes`` random-motion episodes of the original cable (collected in memory,
    seeds ``seed``); each state is a window of the model's history in one episode, its target the
    settled-or-not shape 2 s later in the same episode. For each state, a fresh MPC with the same
    seed solves once with the fp32 model and once with the bfloat16 path (``precision bf16``: the AMX
    kernel where the CPU has AMX, :class:`BF16Predictor` otherwise; ``bf16_kernel``), and once with
    ``bf16-checked`` (the same, DE's close comparisons settled in fp32: :class:`~dloshape.control.mpc.ExactCheck`);
    the chosen decision vectors are then scored by the fp32 model. Reports the relative gap of each
    one's cost over fp32's (median, 95th percentile, max, min, share within 1 %) beside the same gap
    for fp32 with another seed (the yardstick: how far DE's own randomness moves the choice), how
    often the first commands agree, and the candidates ``bf16-checked`` scored again per step.

    ``cost_error_bf16``, ``comparison_error_bf16`` and ``span_error_bf16`` calibrate
    :class:`~dloshape.control.mpc.ExactCheck`'s bounds on states of another dataset (``seed + 1``):
    over fp32 runs of DE, how far bf16 puts each candidate's cost, the difference of every compared
    pair (trial, parent) and each candidate's predicted spans from fp32's (metres, and fractions of
    d_L; :func:`~dloshape.experiments.decisions.approximation_errors`). The study itself is
    :mod:`dloshape.experiments.decisions`; this runs it on ``threads`` torch threads.
    """
    from dloshape.experiments.decisions import decision_study

    _at_least("states", states, 1)
    _at_least("episodes", episodes, 1)
    with torch_threads(threads):
        return decision_study(states, checkpoint, episodes, seed)


def bench_train(epochs: int = TRAIN_EPOCHS, data: str | Path | None = None, episodes: int = TRAIN_EPISODES,
                seed: int = 0, workers: int = 2, threads: int = 0, *, duration: float | None = None,
                spec: ModelSpec | None = None) -> dict[str, Any]:
    """The epoch time of the bundled model's architecture, trained from scratch, and the error it reaches.

    The architecture and the schedule are the bundled checkpoint's (``_bundled_training``: model,
    state, history, sizes, batch size, learning rate, seed, split), run by the one training loop
    (:func:`dloshape.train.train`) for ``epochs`` epochs, on the CPU in fp32 (the default path; no
    autocast), on ``threads`` PyTorch threads (0: PyTorch's default, as ``dloshape train``).

    The data is ``data`` if given (refused where its node count or rate does not suit the
    architecture: :func:`~dloshape.models.checkpoint.check_pairing`), else ``episodes`` episodes of
    the bundled model's cable collected into a temporary folder by ``dloshape collect``'s code
    (:func:`~dloshape.data.collect.collect`, seed ``seed``, on ``workers`` processes, of ``duration``
    seconds: default the collection's 9 s); ``collect_s`` says how long that took, outside every timing.

    Reports ``epoch_s`` (the median over the epochs of each epoch's pass over the training windows,
    the validation after it left out: ``train_seconds`` of the metrics rows) and ``epochs_s`` (each
    epoch's), ``validation_s`` (the median per-epoch validation pass), ``samples_per_second``
    (training windows per second of ``epoch_s``), ``projected_epoch_s_1000`` (an epoch on 1000
    episodes of this length, the bundled model's data), and after the last epoch the validation
    position RMSE in cm at h = 1, 5 and 10 (``val_rmse_cm``, by :func:`dloshape.evaluate.evaluate`,
    on the 7:3 split of training; horizons longer than the episodes allow are left out) beside the
    training loop's own one-step figure (``val_rmse_cm_h1_training``, the model card's). ``threads``
    is ``torch.get_num_threads()`` during training, ``isa_class`` the CPU's vector class
    (:func:`dloshape.results.isa_class`, as ``bench model`` and ``bench mpc`` name their pages).

    ``spec`` replaces the bundled architecture (and ``duration`` shortens the episodes), for a test.

    Raises:
        ConfigError: ``epochs`` or ``episodes`` below 1.
        DataError: ``data`` missing or unreadable, or not of the architecture's node count and rate.
    """
    _at_least("epochs", epochs, 1)
    _at_least("episodes", episodes, 1)
    with torch_threads(threads):
        return _bench_train(epochs, data, episodes, seed, workers, threads, duration, spec)


def _bundled_training() -> tuple[ModelSpec, float, TrainConfig, str]:
    """The bundled model's architecture, rate, training settings and cable name, from its checkpoint."""
    import dataclasses

    from dloshape.models import ModelSpec
    from dloshape.models.checkpoint import CheckpointInfo, load_checkpoint
    from dloshape.pretrained import default_checkpoint
    from dloshape.train import TrainConfig

    path = default_checkpoint()
    payload = load_checkpoint(path)
    info = CheckpointInfo.from_payload(path, payload)
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    # a setting the checkpoint predates was run at its default, as resuming reads it
    config = TrainConfig(**{k: v for k, v in info.train_config.items() if k in names})
    return ModelSpec(**payload["spec"]), info.fps, config, str((info.cable or {}).get("name", "original"))


def _bench_train(epochs: int, data: str | Path | None, episodes: int, seed: int, workers: int, threads: int,
                 duration: float | None, spec: ModelSpec | None) -> dict[str, Any]:
    import dataclasses
    import json
    import tempfile
    from pathlib import Path

    import torch

    from dloshape.data.collect import CollectConfig, collect
    from dloshape.data.store import DatasetInfo, read_info
    from dloshape.data.windows import WindowDataset
    from dloshape.evaluate import evaluate
    from dloshape.models import load_model
    from dloshape.models.checkpoint import check_pairing
    from dloshape.results import isa_class
    from dloshape.sim import CABLES
    from dloshape.train import train

    bundled, fps, schedule, cable = _bundled_training()
    spec = spec or bundled
    # from scratch, a fixed number of epochs, the default CPU fp32 path; saved once, at the end
    config = dataclasses.replace(schedule, epochs=epochs, checkpoint_every=epochs, device="cpu", threads=threads,
                                 precision="fp32", patience=None, init=None, freeze=None, renormalize=False)

    def paired(path: Path) -> DatasetInfo:
        """The dataset's summary, refused where the architecture does not suit it."""
        info = read_info(path)
        check_pairing("bench train (the bundled model's architecture)", spec, fps, against=str(path),
                      nodes=info.nodes, data_fps=info.fps,
                      nodes_hint=f"bench train trains the bundled architecture, for {spec.nodes} nodes")
        return info

    info = None if data is None else paired(Path(data))  # before any work
    with tempfile.TemporaryDirectory(prefix="dloshape-bench-train-") as tmp:
        collected: dict[str, Any] | None = None
        if data is None:
            collection = CollectConfig(cable=CABLES[cable], episodes=episodes, fps=fps, seed=seed)
            if duration is not None:
                collection = dataclasses.replace(collection, duration=duration)
            data = Path(tmp) / "bench.h5"
            start = time.perf_counter()
            collect(collection, data, workers=workers, progress=False)
            collected = {"cable": cable, "episodes": episodes, "duration_s": collection.duration,
                         "fps": collection.fps, "seed": seed, "workers": workers,
                         "seconds": time.perf_counter() - start}
            info = paired(data)
        assert info is not None
        out = Path(tmp) / "bench.pt"
        train(data, spec, config, out, progress=False)
        rows = [json.loads(line) for line in out.with_name(out.name + ".metrics.jsonl").read_text().splitlines()]
        horizons = [h for h in TRAIN_HORIZONS if spec.history + h <= info.frames_per_episode]
        scored = evaluate(data, out, horizons, timing=False)  # what `dloshape evaluate` reports
        model = load_model(out)
        windows = WindowDataset(data, spec.history, spec.state, config.rollout_loss, "train", config.val_fraction,
                                config.split_seed)
        used_threads = torch.get_num_threads()
    epoch_s = float(np.median([r["train_seconds"] for r in rows]))
    return {
        "model": spec.model, "state": spec.state, "history": spec.history, "nodes": info.nodes,
        "hidden": getattr(model, "hidden", spec.hidden), "layers": getattr(model, "layers", spec.layers),
        "params": scored.params, "batch_size": config.batch_size, "lr": config.lr, "seed": config.seed,
        "rollout_loss": config.rollout_loss, "precision": "fp32", "device": "cpu",
        "epochs": epochs, "epoch_s": epoch_s, "epochs_s": [r["train_seconds"] for r in rows],
        "validation_s": float(np.median([r["seconds"] - r["train_seconds"] for r in rows])),
        "samples_per_second": len(windows) / epoch_s,
        "projected_epoch_s_1000": epoch_s * 1000 / info.episodes,
        "val_rmse_cm": {str(h): v for h, v in scored.rmse_cm.items()},
        "val_rmse_cm_h1_training": rows[-1]["val_rmse_cm_h1"], "train_loss": rows[-1]["train_loss"],
        "episodes": info.episodes, "frames_per_episode": info.frames_per_episode,
        "train_episodes": len(windows.episodes), "train_windows": len(windows), "val_windows": scored.windows,
        "val_fraction": config.val_fraction, "split_seed": config.split_seed,
        "data": "collected" if collected is not None else str(data), "collect": collected,
        "collect_s": None if collected is None else collected["seconds"],
        "threads": used_threads, "isa_class": isa_class(),
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
    }


def _cost_gap(scorer: Any, states: np.ndarray, past: np.ndarray, reference: np.ndarray, other: np.ndarray) -> float:
    """The fp32-evaluated MPC cost of ``other``'s first command against ``reference``'s, relative
    (both held over the horizon, as the MPC's decision vector is)."""
    import torch

    s = torch.as_tensor(np.asarray(states, dtype=np.float32))[None]
    u = torch.as_tensor(np.asarray(past, dtype=np.float32))[None]
    costs = scorer.evaluate(s, u, np.stack([reference, other]))
    return float((costs[1] - costs[0]) / abs(costs[0]))
