"""The ``dloshape`` command line: thin wrappers that parse, call the package, and print."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import json
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

from dloshape.errors import ConfigError, DloShapeError, first_line

if TYPE_CHECKING:
    from dloshape.sim.cable import CableSpec

__all__ = ["main"]

MAX_WORKERS = 256  # parallel worker processes of collect, reproduce and bench collect


# --------------------------------------------------------------------------------------------
# Checks of arguments: argparse types (bad values end as argparse's "error: argument --x: ...")
# and checks of outputs, all made before any long work starts.

# Seeds are stored as HDF5 int64 attributes and journal keys: larger ones would fail at the final write.
SEED_MAX = 2**63 - 1


def _int_in(lowest: int, highest: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer in ``lowest..highest`` (no upper end when ``highest`` is None)."""
    span = f"in {lowest}..{highest}" if highest is not None else f">= {lowest}"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer {span}, got {text!r}") from None
        if value < lowest or (highest is not None and value > highest):
            raise argparse.ArgumentTypeError(f"must be an integer {span}, got {value}")
        return value

    return parse


def _finite_in(accept: Callable[[float], bool], span: str) -> Callable[[str], float]:
    """An argparse type: a finite number that ``accept`` takes (NaN and inf are refused); ``span`` says which."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a finite number {span}, got {text!r}") from None
        if not (math.isfinite(value) and accept(value)):
            raise argparse.ArgumentTypeError(f"must be a finite number {span}, got {text}")
        return value

    return parse


def _positive(highest: float = math.inf) -> Callable[[str], float]:
    """An argparse type: a finite number in ``(0, highest]``."""
    return _finite_in(lambda v: 0 < v <= highest, "> 0" if highest == math.inf else f"in (0, {highest:g}]")


def _nonnegative(below: float = math.inf) -> Callable[[str], float]:
    """An argparse type: a finite number in ``[0, below)``."""
    return _finite_in(lambda v: 0 <= v < below, ">= 0" if below == math.inf else f"in [0, {below:g})")


def _named(option: str, check: Callable[[str], Path], value: str) -> Path:
    """``check(value)``, its ConfigError prefixed with the option and the value."""
    try:
        return check(value)
    except ConfigError as exc:
        raise ConfigError(f"{option} {value}: {exc}") from None


def _check_output(path: str | Path, option: str, folder: bool = False, lock: bool = False) -> Path:
    """``path`` as a Path after checking that it can be written, before any work: no parent of it is a
    file, the nearest existing folder takes a new file (tried, not guessed from permission bits), a file
    output is not a folder and a folder output is not a file. ``lock``: the output's lock file goes
    beside a folder output (:mod:`dloshape.locks`), so its parent must take a file too."""
    import tempfile

    path = Path(path)
    if folder and path.exists() and not path.is_dir():
        raise ConfigError(f"{option} {path}: exists and is not a folder")
    if not folder and path.is_dir():
        raise ConfigError(f"{option} {path}: is a folder; give a file name")
    places = [path] if folder and path.is_dir() else []
    if not folder or lock or not path.is_dir():
        nearest = path.parent
        while not nearest.exists() and nearest != nearest.parent:
            nearest = nearest.parent
        places.append(nearest)
    for place in places:
        if not place.is_dir():
            raise ConfigError(f"{option} {path}: {place} is a file, not a folder")
        try:
            fd, probe = tempfile.mkstemp(prefix=".dloshape-write-check-", dir=place)
        except OSError as exc:
            raise ConfigError(f"{option} {path}: cannot write in {place} ({exc.strerror or exc})") from None
        os.close(fd)
        os.unlink(probe)
    return path


def _json(value: Any, indent: int | None = None) -> str:
    """``value`` as JSON text, always valid: a NaN or infinite number becomes ``null`` (``json.dumps``
    would print a bare ``NaN``, which no JSON reader takes)."""

    def finite(v: Any) -> Any:
        if isinstance(v, float):
            return v if math.isfinite(v) else None
        if isinstance(v, dict):
            return {k: finite(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [finite(x) for x in v]
        return v

    return json.dumps(finite(value), allow_nan=False, indent=indent)


def _cmd_cables(args: argparse.Namespace) -> None:
    from dloshape.sim import CABLES, cable_table

    dynamics = None
    if not args.no_pluck:
        from tqdm import tqdm

        from dloshape.sim.modal import pluck

        dynamics = {}
        for name in tqdm(CABLES, desc="pluck", unit="cable", disable=args.json or not sys.stderr.isatty()):
            result = pluck(name)
            dynamics[name] = (result.f1, result.zeta1, result.rings)
    if args.json:
        table = {name: spec.to_dict() for name, spec in CABLES.items()}
        for name, (f1, zeta1, rings) in (dynamics or {}).items():
            table[name].update(f1_hz=f1, zeta1=zeta1, rings=rings)
        print(_json(table, indent=2))
    else:
        print(cable_table(dynamics=dynamics))
        if dynamics is not None:
            print("f1, zeta1: first out-of-plane mode, measured by a pluck at the nominal start "
                  "(dloshape.sim.modal.pluck); rings: the middle node swings past rest at least twice")


def _cable_from_args(args: argparse.Namespace) -> CableSpec:
    import dataclasses

    from dloshape.experiments.presets import cable_named

    spec = cable_named(args.cable)  # a preset, or a benchmark's mismatch cable
    overrides = {name: getattr(args, name) for name in ("length", "diameter", "mass", "segments", "bend_stiffness",
                                                          "nodes") if getattr(args, name, None) is not None}
    if "bend_stiffness" in overrides:
        # Damping is Kelvin-Voigt: keep the preset's retardation time (bend_damping / E*I).
        overrides["bend_damping"] = spec.bend_damping * overrides["bend_stiffness"] / spec.bend_stiffness
    if overrides:
        spec = dataclasses.replace(spec, name=f"{spec.name}-custom", source="custom", **overrides)
    return spec


def _add_rerun_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rerun", metavar="FILE.rrd", help="record it for the Rerun viewer: the nodes, the target, the "
                   "grippers, the error, the commands and the events over time")
    p.add_argument("--rerun-spawn", action="store_true", help="also stream it to a live Rerun viewer (needs a display)")


def _add_cable_args(p: argparse.ArgumentParser) -> None:
    from dloshape.models.base import LIMITS

    p.add_argument("--cable", default="original", help="cable preset (see `dloshape cables`; default: %(default)s)")
    g = p.add_argument_group("custom cable (overrides the preset's fields)")
    g.add_argument("--length", type=_positive(), help="length, m (> 0)")
    g.add_argument("--diameter", type=_positive(), help="diameter, m (> 0, below the length)")
    g.add_argument("--mass", type=_positive(), help="mass, kg (> 0)")
    g.add_argument("--segments", type=_int_in(3, 200), help="simulated segments (3..200)")
    g.add_argument("--bend-stiffness", type=_positive(), help="E*I, N*m^2, > 0 (the damping follows: same "
                   "retardation time)")
    g.add_argument("--nodes", type=_int_in(2, LIMITS["nodes"]), help=f"observed nodes (2..{LIMITS['nodes']}; "
                   "default: the preset's)")


def _cmd_collect(args: argparse.Namespace) -> None:
    from dloshape.data.collect import CollectConfig, collect

    cable = _cable_from_args(args)
    if args.dry_run and not args.real:
        raise ConfigError("--dry-run rehearses a real collection: give it --real CONFIG")
    if args.real:
        _collect_real(args, cable)
        return
    config = CollectConfig(cable=cable, episodes=args.episodes, duration=args.duration,
                           fps=args.fps if args.fps is not None else CollectConfig.fps, seed=args.seed)
    out = _check_output(args.out or f"data/{cable.name}.h5", "--out")
    result = collect(config, out, workers=args.workers or 2, backend=args.backend, address=args.address,
                     progress=not args.quiet, overwrite=args.overwrite)
    _print_collected(result)


def _print_collected(result: Any) -> None:
    if not result.written:
        print(f"{result.path}: already complete ({result.episodes} episodes); nothing to do")
        return
    if result.collected_now == 0:  # a run interrupted in its final write: the file is rebuilt from its journal
        print(f"{result.path}: {result.episodes} episodes written from the journal of the interrupted run "
              f"({result.resumed} resumed, none collected now); dropped attempts: {result.dropped or 'none'}")
        return
    rate = result.collected_now / result.seconds if result.seconds > 0 else float("nan")
    print(f"{result.path}: {result.episodes} episodes ({result.collected_now} now, {result.resumed} resumed) "
          f"in {result.seconds:.1f} s ({rate:.2f} episodes/s); dropped attempts: {result.dropped or 'none'}")


def _collect_real(args: argparse.Namespace, cable: Any) -> None:
    from dloshape.cells.collect_real import collect_real
    from dloshape.cells.real import load_real_config
    from dloshape.data.collect import CollectConfig

    if args.workers is not None or args.backend != "processes" or args.address:
        raise ConfigError("--real collects on the one real cell, one episode after another: drop --workers, "
                          "--backend and --address")
    real = load_real_config(args.real)
    fps = args.fps if args.fps is not None else 1.0 / real.control_period
    config = CollectConfig(cable=cable, episodes=args.episodes, duration=args.duration, fps=fps, seed=args.seed)
    out = _check_output(args.out or f"data/{cable.name}_{'dryrun' if args.dry_run else 'real'}.h5", "--out")
    try:
        result = collect_real(config, real, out, dry_run=args.dry_run, progress=not args.quiet,
                              overwrite=args.overwrite)
    except KeyboardInterrupt:
        raise DloShapeError(f"interrupted: both arms stopped, the episode in progress discarded; finished episodes "
                            f"are kept in {out}.parts; run the same command again to resume") from None
    _print_collected(result)


def _cmd_info(args: argparse.Namespace) -> None:
    from dloshape.data.store import node_speed_stats, read_info

    info = read_info(args.file)
    speeds = node_speed_stats(args.file)
    bound = info.generator.get("motion", {}).get("command_bound", "?")
    if args.json:
        print(_json({**info.to_dict(), "node_speed_m_s": speeds, "command_bound": bound}))
        return
    cable = info.cable
    if not (isinstance(cable.get("name"), str)
            and all(isinstance(cable.get(k), (int, float)) for k in ("length", "diameter", "mass"))):
        raise DloShapeError(f"{info.path}: corrupt dataset attribute 'cable' (it needs a name, and a length, "
                            "diameter and mass in numbers)")
    print(f"{info.path}: dloshape dataset, format {info.format_version}")
    print(f"  cable     {cable['name']}: {cable['length'] * 100:.1f} cm, {cable['diameter'] * 100:.2f} cm, "
          f"{cable['mass']:.3f} kg, n = {info.nodes}")
    print(f"  episodes  {info.episodes} x {info.duration_s:g} s at {info.fps:g} fps = {info.frames} frames")
    print(f"  seed      {info.seed}; dropped attempts {info.dropped or 'none'}")
    print(f"  motion    joint speeds within {bound} rad/s; node speed median {100 * speeds['median']:.1f} cm/s, "
          f"95th percentile {100 * speeds['p95']:.1f} cm/s, max {100 * speeds['max']:.1f} cm/s")
    print(f"  made by   dloshape {info.package_version} on {info.created}")


def _cmd_train(args: argparse.Namespace) -> None:
    import dataclasses

    from dloshape.models import ModelSpec
    from dloshape.train import PRESETS, train

    out = _check_output(args.out, "--out")
    config = PRESETS[args.preset]
    overrides = {k: getattr(args, k) for k in ("epochs", "batch_size", "lr", "seed", "device", "checkpoint_every",
                                               "init", "freeze", "precision", "rollout_loss", "patience")
                 if getattr(args, k) is not None}
    if args.init:
        from dloshape.models import load_checkpoint

        load_checkpoint(args.init)  # a broken file is named before any data is read
    if args.renormalize:
        overrides["renormalize"] = True
    config = dataclasses.replace(config, **overrides)
    spec = ModelSpec(model=args.model, state=args.state, history=args.history, hidden=args.hidden, layers=args.layers)
    result = train(args.data, spec, config, out, progress=not args.quiet)
    if result.epochs_run == 0:
        why = "stopped early before" if result.stopped_early else f"already trained for {config.epochs} epochs"
        print(f"{result.checkpoint}: {why}; nothing to do")
    else:
        print(f"{result.checkpoint}: {result.epochs_run} epochs in {result.seconds:.1f} s"
              + (f" (resumed at epoch {result.resumed_from})" if result.resumed_from else "")
              + (" (stopped early: no improvement)" if result.stopped_early else "")
              + f"; last: {json.dumps(result.final)}")


def _cmd_evaluate(args: argparse.Namespace) -> None:
    from dloshape.evaluate import EvalResult, evaluate, evaluate_baselines, split_of

    if args.checkpoint is None and not args.baselines:
        raise ConfigError("evaluate needs --checkpoint, --baselines or both")
    result = None if args.checkpoint is None else evaluate(args.data, args.checkpoint, args.horizons,
                                                           device=args.device)
    baselines: dict[str, EvalResult] = {}
    if args.baselines:
        split = {}
        if args.checkpoint is not None:  # the checkpoint's own split and state type, so the rows compare
            from dloshape.models import load_model

            model = load_model(args.checkpoint)
            vf, ss = split_of(model)
            split = {"val_fraction": vf, "split_seed": ss, "state": model.spec.state}
        baselines = evaluate_baselines(args.data, args.horizons, device=args.device, **split)  # type: ignore[arg-type]
    if args.json:
        if not args.baselines:
            print(_json(result.to_dict()))  # type: ignore[union-attr]
        else:
            print(_json({"checkpoint": None if result is None else result.to_dict(),
                         "baselines": {k: v.to_dict() for k, v in baselines.items()}}))
        return
    if result is not None:
        for h, v in result.rmse_cm.items():
            print(f"h = {h:>2}: position RMSE {v:.3f} cm")
        print(f"latency {result.latency_ms:.3f} ms ({result.device}, batch 1); params {result.params / 1e6:.3f} M; "
              f"FLOPs/sample {result.flops_per_sample / 1e6:.2f} M; {result.windows} windows")
    if baselines:
        print("baselines (fitted on the training episodes, scored on the same validation episodes), RMSE [cm]:")
        print(f"  {'predictor':<18} " + " ".join(f"h={h:<5}" for h in args.horizons))
        for name, r in baselines.items():
            print(f"  {name:<18} " + " ".join(f"{r.rmse_cm[h]:<7.3f}" for h in args.horizons))


def _cmd_model_info(args: argparse.Namespace) -> None:
    from dloshape.models import ModelSpec, build_model
    from dloshape.models.flops import count_flops

    model = build_model(ModelSpec(model=args.model, state=args.state, history=args.history, nodes=args.nodes,
                                  hidden=args.hidden, layers=args.layers))
    info = {"model": args.model, "state": args.state, "history": args.history, "nodes": args.nodes,
            "params": sum(p.numel() for p in model.parameters()), "flops_per_sample": count_flops(model)}
    if args.json:
        print(_json(info))
    else:
        print(f"{args.model} ({args.state}, m = {args.history}, n = {args.nodes}): "
              f"{info['params'] / 1e6:.3f} M params, {info['flops_per_sample'] / 1e6:.2f} M FLOPs/sample")


def _add_model_args(p: argparse.ArgumentParser, history_default: int = 5) -> None:
    from dloshape.models.base import LIMITS
    from dloshape.models.registry import MODELS

    p.add_argument("--model", default="timeseries", choices=list(MODELS), help="architecture (default: %(default)s)")
    p.add_argument("--state", default="pos", choices=["pos", "pos-vel"],
                   help="pos: Type 2 (positions), pos-vel: Type 1 (positions and velocities); default %(default)s")
    p.add_argument("--history", type=_int_in(1, LIMITS["history"]), default=history_default,
                   help=f"m, past steps in the input (1..{LIMITS['history']}; default: %(default)s; chain-like "
                   "models take 1)")
    p.add_argument("--hidden", type=_int_in(1, LIMITS["hidden"]),
                   help=f"hidden size (1..{LIMITS['hidden']}; default: the model's own)")
    p.add_argument("--layers", type=_int_in(1, LIMITS["layers"]),
                   help=f"layers (1..{LIMITS['layers']}; default: the model's own)")


def _cmd_reproduce(args: argparse.Namespace) -> None:
    from dloshape.experiments.reproduce import check_options, reproduce
    from dloshape.locks import output_lock
    from dloshape.results import default_results_dir, publish

    check_options(args.table, args.checkpoint, args.cable, args.data)

    out = _check_output(args.out or f"runs/{args.table}-{args.preset}", "--out", folder=True, lock=True)
    if args.results:
        _check_output(args.results, "--results", folder=True)
    if args.checkpoint and args.table in ("online", "table3", "table4", "interpolation"):
        from dloshape.models import load_checkpoint

        load_checkpoint(args.checkpoint)  # a broken file is named before the folder is locked
    with output_lock(out):  # one campaign per folder at a time
        md = reproduce(args.table, args.preset, out, checkpoint=args.checkpoint, workers=args.workers,
                       backend=args.backend, cable=args.cable, quiet=args.quiet, data=args.data)
    print(md.read_text())
    print(f"written: {md}")
    # A canonical run (the default --out) is published into docs/results/ of a checkout.
    results = args.results or (default_results_dir() if args.out is None else None)
    name = f"{args.table}-{args.preset}"
    published = publish(md, name, results, pictures=sorted(md.parent.glob("*.png")))
    if published is not None:
        print(f"published: {published}")


def _load_target(spec: str, cable: CableSpec) -> tuple[Any, Any]:
    """The target's node positions, and its joint configuration where it has one (an index target)."""
    import numpy as np

    from dloshape.errors import DataError
    from dloshape.experiments.targets import make_target

    if spec.endswith(".npy"):
        try:
            target = np.load(spec)
        except (OSError, ValueError, EOFError) as exc:  # EOFError: an empty file
            raise DataError(f"{spec}: cannot read the target ({first_line(exc)})") from None
        if not np.issubdtype(target.dtype, np.number) or np.issubdtype(target.dtype, np.complexfloating):
            raise ConfigError(f"{spec}: the target must hold real numbers (node positions, m), got {target.dtype} "
                              "values")
        if target.shape != (cable.n_nodes, 3):
            raise ConfigError(f"{spec}: target has shape {target.shape}, the {cable.name!r} cable needs "
                              f"({cable.n_nodes}, 3)")
        if not np.isfinite(target).all():
            raise ConfigError(f"{spec}: the target contains NaN or inf")
        return target, None
    try:
        index = int(spec)
    except ValueError:
        raise ConfigError(f"--target must be a target index or an .npy file, got {spec!r}") from None
    if not 0 <= index < 10:
        raise ConfigError(f"--target index must be in 0..9 (the cable's target set), got {index}")
    made = make_target(cable, index, seed=0)
    return made.positions, made.joint_positions


def _cmd_control(args: argparse.Namespace) -> None:
    import dataclasses

    from dloshape.control.loop import Method, TrialConfig
    from dloshape.control.mpc import MPC_PRESETS
    from dloshape.experiments.harness import TrialOutputs, run_shape_trial
    from dloshape.experiments.plots import check_plot_path
    from dloshape.models import load_model
    from dloshape.models.fast import default_threads
    from dloshape.pretrained import default_checkpoint

    # Outputs are refused here, named by their option; everything else by the harness, before the arms move.
    video = plot = None
    if args.video:
        from dloshape.sim.render import check_video_path

        video = _check_output(_named("--video", check_video_path, args.video), "--video")
    if args.plot:
        plot = _check_output(_named("--plot", check_plot_path, args.plot), "--plot")
    rerun = _rerun_output(args)
    real = None
    if args.real:
        from dloshape.cells.real import load_real_config
        from dloshape.perception.camera import StereoRig

        real = load_real_config(args.real)
        StereoRig.load(real.calibration)
    cable = _cable_from_args(args)
    model = load_model(args.checkpoint or default_checkpoint())
    target, target_joints = _load_target(args.target, cable)
    method = Method.parse(args.method)
    if method.controller == "oracle" and target_joints is None:
        raise ConfigError("--method oracle needs a target with its joint configuration: a target index, not a .npy")
    mpc = MPC_PRESETS[args.controller]
    mpc = dataclasses.replace(mpc, seed=args.seed, horizon=args.horizon or mpc.horizon)
    config = TrialConfig(method=method, time_limit=args.time_limit, tolerance=args.tolerance, hold=args.hold,
                         latency=args.latency, noise=args.noise, interpolation=args.interpolation, mpc=mpc,
                         settle=TrialConfig().settle if args.controller == "hold" else None,
                         fast_threads=args.threads or default_threads(), precision=args.precision,
                         device=args.device)
    run = run_shape_trial(model, cable, target, config, start=args.seed, perception=args.perception == "stereo",
                          real=real, target_joints=target_joints,
                          outputs=TrialOutputs(video=video, plot=plot, progress_every=None if args.json else 1.0,
                                               rerun=rerun, rerun_spawn=args.rerun_spawn))
    result = run.result
    if args.json:
        print(_json(result.to_dict()))
    else:
        verdict = "success" if result.success else f"failed ({result.failure})"
        print(f"{verdict}: error {100 * result.final_error_m:.2f} cm after {result.time_s:.2f} s "
              f"({result.steps} steps, MPC step {result.mpc_step_ms_mean:.0f} ms)")


def _cmd_export(args: argparse.Namespace) -> None:
    from dloshape.data.rosbag import export_rosbag
    from dloshape.data.store import read_info

    out = _check_output(args.rosbag, "--rosbag", folder=True)
    info = read_info(args.file)  # the dataset is checked before anything is written
    for k in args.episodes or []:
        if k >= info.episodes:
            raise ConfigError(f"--episodes {k}: {args.file} has episodes 0..{info.episodes - 1}")
    bags = export_rosbag(args.file, out, args.episodes)
    print(f"wrote {len(bags)} ROS 2 bag{'s' * (len(bags) != 1)} to {out}/ (one per episode, {info.fps:g} Hz)")


def _cmd_import(args: argparse.Namespace) -> None:
    from dloshape.data.rosbag import BagTopics, import_rosbag

    if Path(args.out).suffix.lower() not in (".h5", ".hdf5"):
        raise ConfigError(f"--out {args.out}: a dataset file ends in .h5")
    out = _check_output(args.out, "--out")
    if out.exists() and not args.overwrite:
        raise ConfigError(f"--out {out}: exists; pass --overwrite to replace it")
    cable = None
    if args.cable is not None:
        from dloshape.experiments.presets import cable_named

        cable = cable_named(args.cable)
    joints, nodes, commands = args.topics
    summary = import_rosbag(args.bags, out, BagTopics(joints=joints, nodes=nodes, commands=commands), cable=cable,
                            fps=args.fps)
    if args.json:
        print(json.dumps(summary))
    else:
        trimmed = f", {summary['trimmed_frames']} frames trimmed to the shortest" if summary["trimmed_frames"] else ""
        print(f"wrote {out}: {summary['episodes']} episodes of {summary['frames_per_episode']} frames at "
              f"{summary['fps']:g} fps, {summary['nodes']} nodes{trimmed}")


def _rerun_output(args: argparse.Namespace) -> Path | None:
    """``--rerun FILE.rrd`` checked (name, writable, rerun-sdk installed) before any work; ``None`` if not given."""
    from dloshape.experiments.rerun_recording import check_rerun, check_rrd_path

    path = None
    if args.rerun:
        path = _check_output(_named("--rerun", check_rrd_path, args.rerun), "--rerun")
    if path is not None or args.rerun_spawn:
        check_rerun(path)
    return path


def _cmd_view(args: argparse.Namespace) -> None:
    from dloshape.data.store import load_episodes, read_info
    from dloshape.experiments.rerun_recording import RerunRecorder
    from dloshape.sim.cable import CableSpec
    from dloshape.sim.env import DualArmCableEnv

    if not (args.rerun or args.rerun_spawn):
        raise ConfigError("view needs --rerun FILE.rrd or --rerun-spawn")
    rerun = _rerun_output(args)
    info = read_info(args.file)
    if args.episode >= info.episodes:
        raise ConfigError(f"--episode {args.episode}: {args.file} has episodes 0..{info.episodes - 1}")
    try:
        cable = CableSpec.from_dict(info.cable)
    except (TypeError, ValueError, KeyError) as exc:
        raise DloShapeError(f"{info.path}: corrupt dataset attribute 'cable' ({exc})") from None
    episode = load_episodes(args.file)[args.episode]
    grippers = DualArmCableEnv(cable).grip_positions_at(episode["joint_positions"])
    with RerunRecorder(f"{Path(args.file).name} episode {args.episode}", rerun, spawn=args.rerun_spawn) as recorder:
        for t, (positions, time_s) in enumerate(zip(episode["positions"], episode["time"], strict=True)):
            recorder.frame(t, float(time_s), positions, grippers=grippers[t], command=episode["commands"][t])
        recorder.event(f"episode {args.episode}: {len(episode['time'])} frames at {info.fps:g} fps")
    if rerun is not None:
        print(f"wrote {rerun}: episode {args.episode} of {args.file} ({len(episode['time'])} frames); open it with "
              f"`rerun {rerun}`")


def _cmd_stability(args: argparse.Namespace) -> None:
    import dataclasses

    from dloshape.experiments.stability import target_set_stability
    from dloshape.models import load_model
    from dloshape.pretrained import default_checkpoint

    cable = _cable_from_args(args)
    model = load_model(args.checkpoint or default_checkpoint())
    rows = []
    for row in target_set_stability(model, cable, args.targets, args.bound, args.seed):
        rows.append(dataclasses.asdict(row))
        if not args.json:
            verdict = "locally asymptotically stable" if row.stable else "not shown stable"
            print(f"target {row.target}: min |lambda|_max = {row.spectral_radius:.4f}  ({verdict})", flush=True)
    if args.json:
        print(_json({"cable": cable.name, "targets": rows}))


def _load_world_from_board(path: str) -> Any:
    """The --world-from-board pose, read and checked before any image is."""
    import numpy as np

    from dloshape.errors import DataError
    from dloshape.perception.calibration import check_world_from_board

    if not Path(path).is_file():
        raise DataError(f"--world-from-board {path}: no such file")
    with open(path, "rb") as f:
        if f.read(6) != b"\x93NUMPY":
            raise DataError(f"--world-from-board {path}: not a .npy file (save the 4x4 matrix with numpy.save)")
    try:
        pose = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise DataError(f"--world-from-board {path}: not a readable .npy file ({first_line(exc)})") from None
    try:
        return check_world_from_board(pose)
    except ConfigError as exc:
        raise ConfigError(f"--world-from-board {path}: {exc}") from None


def _cmd_calibrate(args: argparse.Namespace) -> None:
    import glob

    import numpy as np

    from dloshape.errors import DataError
    from dloshape.perception.calibration import check_board, stereo_calibrate
    from dloshape.perception.stereo import _cv2

    cv2 = _cv2()
    try:
        cols, rows = (int(v) for v in args.board.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--board must look like 9x6 (inner corners), got {args.board!r}") from None
    check_board((cols, rows), args.square)  # before any image is read
    world = _load_world_from_board(args.world_from_board) if args.world_from_board else None
    out = _check_output(args.out, "--out")
    files = [sorted(glob.glob(pattern)) for pattern in (args.first, args.second)]
    if not files[0] or len(files[0]) != len(files[1]):
        raise DataError(f"need the same, non-zero number of images for both cameras, got {len(files[0])} and "
                        f"{len(files[1])}")
    images = [[cv2.imread(f, cv2.IMREAD_GRAYSCALE) for f in group] for group in files]
    for group, names in zip(images, files, strict=True):
        for image, name in zip(group, names, strict=True):
            if image is None:
                raise DataError(f"{name}: not a readable image")
    rig, rms = stereo_calibrate(images[0], images[1], (cols, rows), args.square, world_from_board=world)
    rig.save(out)
    print(f"{out}: stereo calibration from {len(files[0])} pairs, RMS reprojection error {rms:.3f} px, "
          f"baseline {100 * float(np.linalg.norm(rig.first.centre - rig.second.centre)):.1f} cm")


def _cmd_demo(args: argparse.Namespace) -> None:
    from dloshape.demo import run_control_demo, run_demo

    out = _check_output(args.out, "--out", folder=True)
    if args.scripted:
        print(f"dloshape demo: scripted dual-arm motion with the {args.cable!r} cable, {args.duration:g} s")
        result = run_demo(out=out, duration=args.duration, cable=args.cable, video=not args.no_video)
    else:
        result = run_control_demo(out=out, method=args.method, time_limit=args.time_limit,
                                  video=not args.no_video, checkpoint=args.checkpoint)
        verdict = "SUCCESS" if result["success"] else f"FAILED ({result['failure']})"
        print(f"{verdict}: final error {100 * result['final_error_m']:.2f} cm after {result['time_s']:.2f} s "
              f"simulated ({result['wall_s']:.0f} s wall, MPC step {result['mpc_step_ms_mean']:.0f} ms)")
    for key, value in result.items():
        print(f"  {key}: {value}")


def _refuse_busy(load: float | None, when: str) -> None:
    """A one-line refusal to publish timings from a busy machine (``--allow-busy`` overrides it)."""
    from dloshape.results import busy

    if busy(load):
        raise DloShapeError(f"--results: the machine is busy (load average {load:.2f} on {os.cpu_count()} cores "
                            f"{when}): timings taken under load are not comparable; publish anyway with "
                            "--allow-busy, which says so in the stamp")


def _cmd_bench(args: argparse.Namespace) -> None:
    from dloshape import bench
    from dloshape.results import conditions, load_average

    if args.allow_busy and not args.results:
        raise DloShapeError("--allow-busy: only with --results (it lets a busy machine publish)")
    if args.results:
        _check_output(args.results, "--results", folder=True)
    before = load_average()
    if args.results and not args.allow_busy:
        _refuse_busy(before, "before the run")
    if args.target == "sim":
        result = bench.bench_sim(cable=args.cable, steps=args.steps or 600, seed=args.seed)
    elif args.target == "mpc":
        result = bench.bench_mpc(steps=args.steps or 5, checkpoint=args.checkpoint)
    elif args.target == "decisions":
        result = bench.bench_decisions(states=args.steps or 200, checkpoint=args.checkpoint, seed=args.seed)
    elif args.target == "model":
        result = bench.bench_model(repeats=args.repeats)
    elif args.target == "collect":
        result = bench.bench_collect(episodes=args.episodes, workers=args.workers, cable=args.cable, seed=args.seed)
    else:  # argparse restricts the choices
        raise DloShapeError(f"unknown benchmark {args.target!r}")
    result["conditions"] = conditions(before, load_average())  # every bench: CPU, load before and after
    if args.json:
        print(_json(result))
    else:
        for key, value in result.items():
            print(f"{key}: {value}")
    if args.results:
        from dloshape.results import isa_class, publish

        # speed depends on the CPU's vector class: one published run per class (bench-mpc-avx2.md, ...)
        name = f"bench-{args.target}-{isa_class()}" if args.target in ("mpc", "model") else f"bench-{args.target}"
        load = result["conditions"]
        if not args.allow_busy:
            _refuse_busy(load["load_average_after"], "after the run; the figures above are not published")
        warning = ""
        if load["busy"]:
            warning = (f"Published from a busy machine (--allow-busy): load average {load['load_average_before']:.2f} "
                       f"before, {load['load_average_after']:.2f} after, on {load['cores']} cores; not comparable "
                       "with a quiet run")
        md = f"# `dloshape bench {args.target}`\n\n```json\n{json.dumps(result, indent=1)}\n```\n"
        print(f"published: {publish(md, name, args.results, warning=warning)}")


def build_parser() -> argparse.ArgumentParser:
    from dloshape import __version__
    from dloshape.control.loop import METHODS, TrialConfig
    from dloshape.control.mpc import MAX_HORIZON, MPC_PRESETS
    from dloshape.data.collect import CollectConfig
    from dloshape.demo import DEMO_METHODS, DEMO_TIME_LIMIT
    from dloshape.models.base import LIMITS
    from dloshape.models.fast import PRECISIONS

    # The defaults of the options below are the dataclasses' own.
    trial = TrialConfig()
    collect = SimpleNamespace(**{f.name: f.default for f in dataclasses.fields(CollectConfig)})

    parser = argparse.ArgumentParser(prog="dloshape", description="Data-driven 3D shape control of cables held by "
                                     "a dual-arm robot (UR5e + RB5-850E).")
    parser.add_argument("--version", action="version", version=f"dloshape {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("cables", help="print the cable presets (Tables III and IV) with their measured first mode")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--no-pluck", action="store_true", help="skip the pluck that measures f1 and zeta1 (a few seconds)")
    p.set_defaults(func=_cmd_cables)

    p = sub.add_parser("demo", help="run the main job on built-in defaults and write results to ./dloshape-demo/")
    p.add_argument("--out", default="dloshape-demo", help="output folder (default: %(default)s)")
    p.add_argument("--method", default=DEMO_METHODS[-1], choices=DEMO_METHODS,
                   help="controller (default: %(default)s)")
    p.add_argument("--time-limit", type=_positive(), default=DEMO_TIME_LIMIT,
                   help="seconds of simulated time, > 0 (default: %(default)s)")
    p.add_argument("--checkpoint", help="model (default: the bundled pretrained model)")
    p.add_argument("--scripted", action="store_true", help="run the scripted arm motion instead (no model)")
    p.add_argument("--duration", type=_positive(), default=6.0,
                   help="scripted: simulated seconds, at least 4 control periods (0.2 s; default: %(default)s)")
    p.add_argument("--cable", default="original", help="scripted: cable preset (default: %(default)s)")
    p.add_argument("--no-video", action="store_true", help="write only the picture")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("collect", help="record random dual-arm trajectories into an HDF5 dataset (resumable)")
    _add_cable_args(p)
    p.add_argument("--episodes", type=_int_in(1), default=collect.episodes, help="number of episodes, >= 1 (default: "
                   "%(default)s)")
    p.add_argument("--duration", type=_positive(), default=collect.duration,
                   help="seconds per episode: at least 2 frames, and duration * fps a whole number (default: "
                   "%(default)s)")
    p.add_argument("--fps", type=_positive(), default=None,
                   help=f"frames per second, > 0; 1/fps a multiple of the physics step (default: {collect.fps:g}; "
                   "with --real, the cell's rate)")
    p.add_argument("--seed", type=_int_in(0, SEED_MAX), default=collect.seed,
                   help="root seed, 0..2^63 - 1 (default: %(default)s)")
    p.add_argument("--workers", type=_int_in(1, MAX_WORKERS), default=None,
                   help=f"parallel workers, 1..{MAX_WORKERS} (default: 2)")
    p.add_argument("--backend", choices=["processes", "ray"], default="processes", help="where episodes run")
    p.add_argument("--address", help="Ray cluster address (default: start a local Ray instance)")
    p.add_argument("--real", metavar="CONFIG", help="record on the real cell of this real-cell JSON file, through "
                   "the safety layer with stereo perception (docs/real_world.md)")
    p.add_argument("--dry-run", action="store_true", help="with --real: simulated robots and cameras stand in")
    p.add_argument("--out", help="output file (default: data/<cable>.h5; with --real, data/<cable>_real.h5 or "
                   "data/<cable>_dryrun.h5)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_collect)

    p = sub.add_parser("info", help="summarise a dataset file")
    p.add_argument("file", help="dataset file (.h5)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser("export", help="write a dataset's episodes as ROS 2 bags, one per episode (rosbags)")
    p.add_argument("file", help="dataset file (.h5)")
    p.add_argument("--rosbag", required=True, metavar="OUT", help="folder the bags go in (OUT/episode_<K>/)")
    p.add_argument("--episodes", type=_int_in(0), nargs="+", metavar="K",
                   help="episodes to export, >= 0 (default: all)")
    p.set_defaults(func=_cmd_export)

    p = sub.add_parser("view", help="record a dataset episode for the Rerun viewer")
    p.add_argument("file", help="dataset file (.h5)")
    p.add_argument("--episode", type=_int_in(0), default=0, help="episode, in file order, >= 0 (default: %(default)s)")
    _add_rerun_args(p)
    p.set_defaults(func=_cmd_view)

    p = sub.add_parser("import", help="turn ROS 2 bags (one episode each) into a dataset")
    p.add_argument("bags", nargs="+", metavar="BAG", help="bag folders, or folders of them")
    p.add_argument("--topics", nargs=3, metavar=("JOINTS", "NODES", "COMMANDS"),
                   default=["/joint_states", "/cable/nodes", "/velocity_controller/commands"],
                   help="sensor_msgs/JointState, sensor_msgs/PointCloud2 and std_msgs/Float64MultiArray topics "
                   "(default: %(default)s)")
    p.add_argument("--cable", help="the cable in the bags (default: the one an exported bag names)")
    p.add_argument("--fps", type=_positive(), default=None, help="the rate the node clouds keep, > 0 (default: the "
                   "exported bag's, else measured)")
    p.add_argument("--out", required=True, help="dataset file to write (.h5)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_import)

    p = sub.add_parser("train", help="train a dynamics model on a dataset (resumable)")
    p.add_argument("--data", required=True, help="dataset file from `dloshape collect`")
    _add_model_args(p)
    p.add_argument("--preset", choices=["quick", "paper"], default="quick", help="training schedule (default: "
                   "%(default)s; paper: Adam 1e-4, batch 512, 1000 epochs)")
    p.add_argument("--epochs", type=_int_in(1), help="override the preset's epochs (>= 1)")
    p.add_argument("--batch-size", type=_int_in(1), help="override the preset's batch size (>= 1)")
    p.add_argument("--lr", type=_positive(), help="override the preset's learning rate (> 0)")
    p.add_argument("--seed", type=_int_in(0, SEED_MAX), help="override the preset's seed (0..2^63 - 1)")
    p.add_argument("--checkpoint-every", type=_int_in(1), help="epochs between checkpoints (>= 1)")
    p.add_argument("--device", choices=["cpu", "cuda", "auto"], help="override the device (default: auto)")
    p.add_argument("--precision", choices=["fp32", "bf16"], help="bf16: train under bfloat16 autocast (AMX / "
                   "AVX512-BF16 GEMMs; weights and optimizer stay fp32; default: fp32)")
    p.add_argument("--rollout-loss", type=_int_in(1, 1000), metavar="H",
                   help="take the loss over an H-step recursive rollout, the model's own predictions fed back "
                   "(1..1000; default: 1, the one-step loss); each window costs H passes")
    p.add_argument("--patience", type=_int_in(1), help="stop once the validation RMSE at h = 1 has not improved by "
                   "1 %% on its best for this many epochs in a row (>= 1; default: run every epoch)")
    p.add_argument("--init", metavar="CKPT", help="fine-tune: start from this checkpoint (same model, state, "
                   "history and node count; its sizes are taken)")
    p.add_argument("--freeze", choices=["lstm"], help="with --init: keep its LSTM layers fixed, train the head")
    p.add_argument("--renormalize", action="store_true", help="with --init: fit the normalisation to the new "
                   "data (default: keep the checkpoint's, on which its weights were learnt)")
    p.add_argument("--out", required=True, help="checkpoint file (.pt); metrics go to <out>.metrics.jsonl")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("evaluate", help="rollout RMSE, latency, params and FLOPs of a checkpoint (and baselines)")
    p.add_argument("--data", required=True, help="dataset file (its validation episodes are used)")
    p.add_argument("--checkpoint", help="checkpoint from `dloshape train` (required unless --baselines)")
    p.add_argument("--baselines", action="store_true", help="also score persistence, constant velocity and the "
                   "ridge model (m = 1, 3, 5, 7), fitted on the training episodes of the checkpoint's split")
    p.add_argument("--horizons", type=_int_in(1, 1000), nargs="+", default=[1, 2, 5, 10],
                   help="rollout horizons, 1..1000 steps (default: 1 2 5 10)")
    p.add_argument("--device", default="cpu", help="device for latency and rollouts: cpu, cuda or cuda:N "
                   "(default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser("model-info", help="parameters and FLOPs of a model, without data")
    _add_model_args(p)
    p.add_argument("--nodes", type=_int_in(2, LIMITS["nodes"]), default=24,
                   help=f"cable nodes n, 2..{LIMITS['nodes']} (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_model_info)

    p = sub.add_parser("control", help="drive the simulated cable to a target shape (Algorithm 1)")
    p.add_argument("--checkpoint", help="model checkpoint (default: the bundled pretrained model)")
    _add_cable_args(p)
    p.add_argument("--target", default="0", help="index 0..9 into the cable's target set, or an (n, 3) .npy file")
    p.add_argument("--method", default=str(trial.method), choices=METHODS,
                   help="MPC, + online learning, + interpolation (default: %(default)s)")
    p.add_argument("--interpolation", default=trial.interpolation, choices=["index", "arclength"],
                   help="node-count mapping (default: %(default)s)")
    p.add_argument("--time-limit", type=_positive(), default=trial.time_limit,
                   help="seconds, > 0 (default: %(default)s)")
    p.add_argument("--hold", type=_nonnegative(), default=trial.hold,
                   help="seconds the error must stay below the tolerance for success (default: %(default)s: once)")
    p.add_argument("--latency", type=_int_in(0, 100), default=trial.latency,
                   help="K, 0..100: act on the measurement K control steps old (default: %(default)s)")
    p.add_argument("--noise", type=_nonnegative(1.0), default=trial.noise,
                   help="Gaussian noise on every observed node, m, in [0, 1) (default: %(default)s)")
    p.add_argument("--tolerance", type=_positive(), default=trial.tolerance,
                   help="success threshold e, m, > 0 (default: %(default)s)")
    p.add_argument("--controller", choices=list(MPC_PRESETS), default="hold",
                   help="the MPC's plan: hold (move, then stop, over a 0.8 s horizon, with the stop-and-settle "
                   "rule) or paper (the paper's H = 5 held command; default: %(default)s)")
    p.add_argument("--horizon", type=_int_in(1, MAX_HORIZON),
                   help=f"MPC horizon h, 1..{MAX_HORIZON} steps (default: the controller's, "
                   f"{'/'.join(str(c.horizon) for c in MPC_PRESETS.values())})")
    p.add_argument("--seed", type=_int_in(0, SEED_MAX), default=0,
                   help="start configuration and DE seed, >= 0 (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--video", help="write a video of the trial (.mp4 or .gif)")
    p.add_argument("--plot", help="write a Fig. 5-style picture of the trial (.png, or .pdf, .svg, ...)")
    _add_rerun_args(p)
    p.add_argument("--real", metavar="CONFIG", help="drive the real arms: a real-cell JSON file (docs/real_world.md)")
    p.add_argument("--perception", choices=["none", "stereo"], default="none",
                   help="stereo: observe the cable through the two virtual cameras and its markers instead of "
                        "the simulator's ground truth")
    p.add_argument("--precision", choices=list(PRECISIONS), default=trial.precision,
                   help="the model's arithmetic in the MPC: fp32 (exact), bf16 (AMX / AVX512-BF16 GEMMs, fp32 "
                   "accumulation), bf16-checked (bf16, with DE's comparisons that bf16's error could decide "
                   "otherwise settled in fp32: fp32's decisions wherever bf16's error stays within its measured "
                   "bound; a little slower than bf16) or auto (bf16-checked on AMX tiles where the CPU has them, "
                   "else fp32; default: %(default)s)")
    p.add_argument("--threads", type=int, choices=[1, 2], help="threads of the model's fast path (default: 2 "
                   "where the machine has two cores; use 1 when running trials in parallel)")
    p.add_argument("--device", default=trial.device, help="where the model runs: cpu (the fast paths), cuda or "
                   "cuda:N (PyTorch's kernels, fp32; default: %(default)s)")
    p.set_defaults(func=_cmd_control)

    p = sub.add_parser("stability", help="Jacobian spectral radius at each target shape (the paper's Appendix)")
    p.add_argument("--checkpoint", help="model checkpoint (default: the bundled pretrained model)")
    _add_cable_args(p)
    p.add_argument("--targets", type=_int_in(1, 10), default=10,
                   help="how many of the cable's 10 targets, 1..10 (default: %(default)s)")
    p.add_argument("--bound", type=_positive(math.pi), help="epsilon, the command bound of the minimisation, in "
                   "(0, pi] rad/s (default: the MPC's)")
    p.add_argument("--seed", type=_int_in(0, SEED_MAX), default=0, help="DE seed, >= 0 (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_stability)

    p = sub.add_parser("calibrate", help="stereo calibration from checkerboard image pairs (OpenCV)")
    p.add_argument("--first", required=True, help="glob of the first camera's images, e.g. 'calib/upper/*.png'")
    p.add_argument("--second", required=True, help="glob of the second camera's images, same order")
    p.add_argument("--board", default="9x6", help="inner corners per row x per column, each >= 2 (default: "
                   "%(default)s)")
    p.add_argument("--square", type=_positive(1.0), required=True, help="square side, m, in (0, 1]")
    p.add_argument("--world-from-board", help=".npy 4x4 pose (a rigid transform) of the first pair's board in the "
                   "robot frame")
    p.add_argument("--out", required=True, help="calibration file (.json)")
    p.set_defaults(func=_cmd_calibrate)

    p = sub.add_parser("reproduce", help="re-run a table of the paper (resumable) and write it beside the paper's")
    p.add_argument("table", choices=["table1", "table2", "table3", "table4", "interpolation", "online", "finetune"],
                   help="which table (table4: Table IV's protocol in the simulator with stereo perception in the "
                   "loop; interpolation: index vs arc-length on the n = 28 and n = 12 cables; online: how much "
                   "online learning changes the predictions within a trial, at several learning rates; finetune: "
                   "a model of another hose fine-tuned on 160 episodes against one trained from scratch on them)")
    from dloshape.experiments.presets import TABLE1_PRESETS, TABLE2_PRESETS, TABLE3_PRESETS, TABLE4_PRESETS

    p.add_argument("--preset", choices=list(dict.fromkeys([*TABLE1_PRESETS, *TABLE2_PRESETS, *TABLE3_PRESETS,
                                                           *TABLE4_PRESETS])),
                   default="quick", help="size and protocol (default: %(default)s). table1: standard: 1000 episodes, "
                   "Type 2 at m = 1, 3, 5, 7 with 3 seeds each under one early-stopping rule, beside the baselines. "
                   "table3: paper: targets from the "
                   "held-out frames of data/<cable>.h5, home starts; near: the paper's sizes on generated targets; "
                   "hard: targets further away; peer: Yu et al.'s e = 1.8 cm held 1 s, every controller (MPC in bf16), "
                   "on the original cable (peer-shorter: on the shorter one; peer-h10: its MPC row with H = 10; "
                   "peer-hold: the default controller on the six cables, beside the oracle); "
                   "realtime: paper with a one-step measurement delay and 3 mm node noise; quick-bf16: quick with "
                   "the MPC's model in bfloat16 (quick-bf16-checked: with precision bf16-checked); "
                   "mismatch: cables the model was not trained on")
    p.add_argument("--data", help="table3 paper: the folder of <cable>.h5 datasets its targets come from "
                   "(default: data)")
    p.add_argument("--out", help="output folder (default: runs/<table>-<preset>)")
    p.add_argument("--workers", type=_int_in(1, MAX_WORKERS), default=2,
                   help=f"parallel workers, 1..{MAX_WORKERS} (default: %(default)s)")
    p.add_argument("--backend", choices=["processes", "ray"], default="processes", help="table3: where trials run")
    p.add_argument("--checkpoint", help="table3: the model (default: the bundled pretrained model); table4: a "
                   "model of the real cables (n = 7), required")
    p.add_argument("--cable", help="online: the cable to replay (default: shorter)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--results", metavar="DIR", help="also publish the table, stamped with date, machine and command, "
                   "into DIR (default: docs/results/ of a checkout when --out is the default)")
    p.set_defaults(func=_cmd_reproduce)

    p = sub.add_parser("bench", help="speed benchmarks, JSON output with --json")
    p.add_argument("target", choices=["sim", "collect", "model", "mpc", "decisions"],
                   help="what to benchmark (decisions: the bf16 path's MPC decisions against fp32's on 200 states)")
    p.add_argument("--repeats", type=_int_in(1), default=500,
                   help="timed calls per case, >= 1 (model; default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--cable", default="original", help="cable preset (sim; default: %(default)s)")
    p.add_argument("--steps", type=_int_in(1), help="control steps to time, >= 1 (default: sim 600, mpc 5); "
                   "decisions: states compared (default: 200)")
    p.add_argument("--checkpoint", help="model for the mpc benchmark (default: untrained weights; timing only) and "
                   "for decisions (default: the bundled model)")
    p.add_argument("--episodes", type=_int_in(1), default=100,
                   help="episodes to collect, >= 1 (collect; default: %(default)s)")
    p.add_argument("--workers", type=_int_in(1, MAX_WORKERS), default=2,
                   help=f"worker processes, 1..{MAX_WORKERS} (collect; default: %(default)s)")
    p.add_argument("--seed", type=_int_in(0, SEED_MAX), default=0, help="random seed, >= 0 (default: %(default)s)")
    p.add_argument("--results", metavar="DIR", help="also publish the figures, stamped with date, machine and "
                   "command, into DIR (e.g. docs/results); refused where the load average exceeds the core count "
                   "before or after the run")
    p.add_argument("--allow-busy", action="store_true", help="publish (--results) even from a busy machine; "
                   "the stamp then says so")
    p.set_defaults(func=_cmd_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``dloshape`` console script; returns the exit status."""
    import warnings

    parser = build_parser()
    args = parser.parse_args(argv)
    for name, value in vars(args).items():  # an empty path or name is a mistake, never "not given"
        if value == "":
            print(f"dloshape: error: argument --{name.replace('_', '-')}: must not be empty", file=sys.stderr)
            return 2
    # A path or name the terminal's encoding cannot show is escaped, not a UnicodeEncodeError
    # (PYTHONIOENCODING=ascii); the streams' own setting is restored on return.
    streams = [(s, s.errors) for s in (sys.stdout, sys.stderr) if isinstance(s, io.TextIOWrapper)]
    with warnings.catch_warnings(), contextlib.ExitStack() as restore:  # main() may run inside another program
        for stream, errors in streams:
            stream.reconfigure(errors="backslashreplace")
            restore.callback(stream.reconfigure, errors=errors)
        # A warning is one line too: "dloshape: warning: ...".
        warnings.showwarning = lambda message, *_a, **_k: print(f"dloshape: warning: {message}", file=sys.stderr)
        try:
            args.func(args)
        except DloShapeError as exc:
            print(f"dloshape: error: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print("dloshape: interrupted", file=sys.stderr)
            return 130
        except BrokenPipeError:  # the reader went away (``dloshape cables --json | head``): quiet, as CLI tools are
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())  # so that Python's own flush at exit does not fail again
            return 141  # 128 + SIGPIPE
    return 0


if __name__ == "__main__":
    sys.exit(main())
