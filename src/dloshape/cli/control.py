"""The control commands: ``control`` (one closed-loop trial) and ``stability`` (the Appendix's check)."""

from __future__ import annotations

import argparse
import math
from typing import TYPE_CHECKING, Any

from dloshape.cli.options import (
    SEED_MAX,
    add_cable_args,
    add_rerun_args,
    as_json,
    cable_from_args,
    check_output,
    int_in,
    named,
    nonnegative,
    positive,
    rerun_output,
)
from dloshape.errors import ConfigError

if TYPE_CHECKING:
    from dloshape.sim.cable import CableSpec

__all__ = ["add_parser"]


def add_parser(sub: Any) -> None:
    """Add ``control`` and ``stability`` to the subcommands ``sub``."""
    from dloshape.control.interpolate import METHODS as INTERPOLATIONS
    from dloshape.control.loop import DEFAULT_METHOD, METHODS, TrialConfig
    from dloshape.control.mpc import MAX_HORIZON, MPC_PRESETS
    from dloshape.experiments.targets import TARGETS_PER_CABLE
    from dloshape.models.fast import PRECISIONS

    trial = TrialConfig()  # the options' defaults are the trial's own
    p = sub.add_parser("control", help="drive the simulated cable to a target shape (Algorithm 1)")
    p.add_argument("--checkpoint", help="model checkpoint (default: the bundled pretrained model)")
    add_cable_args(p)
    p.add_argument("--target", default="0", help=f"index 0..{TARGETS_PER_CABLE - 1} into the cable's target set, "
                   "or an (n, 3) .npy file")
    p.add_argument("--method", default=DEFAULT_METHOD, choices=METHODS,
                   help="ends: the end servo (no model; on the arms' kinematics, simulated or real); mpc: DE-MPC over "
                   "the model, + online learning (ol), + interpolation (i); jacobian: Jacobian servoing; oracle: the "
                   "joint servo to the target's joints (default: %(default)s)")
    p.add_argument("--interpolation", default=trial.interpolation, choices=INTERPOLATIONS,
                   help="node-count mapping (default: %(default)s)")
    p.add_argument("--time-limit", type=positive(), default=trial.time_limit,
                   help="seconds, > 0 (default: %(default)s)")
    p.add_argument("--hold", type=nonnegative(), default=trial.hold,
                   help="seconds the error must stay below the tolerance for success (default: %(default)s: once)")
    p.add_argument("--latency", type=int_in(0, 100), default=trial.latency,
                   help="K, 0..100: act on the measurement K control steps old (default: %(default)s)")
    p.add_argument("--noise", type=nonnegative(1.0), default=trial.noise,
                   help="Gaussian noise on every observed node, m, in [0, 1) (default: %(default)s)")
    p.add_argument("--tolerance", type=positive(), default=trial.tolerance,
                   help="success threshold e, m, > 0 (default: %(default)s)")
    p.add_argument("--controller", choices=list(MPC_PRESETS), default="hold",
                   help="the MPC's plan (--method mpc...): hold (move, then stop, over a 0.8 s horizon, with the "
                   "stop-and-settle rule) or paper (the paper's H = 5 held command; default: %(default)s)")
    p.add_argument("--horizon", type=int_in(1, MAX_HORIZON),
                   help=f"MPC horizon h, 1..{MAX_HORIZON} steps (default: the controller's, "
                   f"{'/'.join(str(c.horizon) for c in MPC_PRESETS.values())})")
    p.add_argument("--seed", type=int_in(0, SEED_MAX), default=0,
                   help="start configuration and DE seed, >= 0 (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--video", help="write a video of the trial (.mp4 or .gif)")
    p.add_argument("--plot", help="write a Fig. 5-style picture of the trial (.png, or .pdf, .svg, ...)")
    add_rerun_args(p)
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
    add_cable_args(p)
    p.add_argument("--targets", type=int_in(1, TARGETS_PER_CABLE), default=TARGETS_PER_CABLE,
                   help=f"how many of the cable's {TARGETS_PER_CABLE} targets, 1..{TARGETS_PER_CABLE} (default: "
                   "%(default)s)")
    p.add_argument("--bound", type=positive(math.pi), help="epsilon, the command bound of the minimisation, in "
                   "(0, pi] rad/s (default: the MPC's)")
    p.add_argument("--seed", type=int_in(0, SEED_MAX), default=0, help="DE seed, >= 0 (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_stability)


def _load_target(spec: str, cable: CableSpec) -> tuple[Any, Any]:
    """The ``--target``'s node positions, and its joint configuration where it has one (an index target)."""
    from dloshape.experiments.targets import TARGETS_PER_CABLE, make_target, read_target_file

    if spec.endswith(".npy"):
        return read_target_file(spec, cable), None
    try:
        index = int(spec)
    except ValueError:
        raise ConfigError(f"--target must be a target index or an .npy file, got {spec!r}") from None
    if not 0 <= index < TARGETS_PER_CABLE:
        raise ConfigError(f"--target index must be in 0..{TARGETS_PER_CABLE - 1} (the cable's target set), "
                          f"got {index}")
    made = make_target(cable, index, seed=0)
    return made.positions, made.joint_positions


def _cmd_control(args: argparse.Namespace) -> None:
    import dataclasses

    from dloshape.control.loop import Method, TrialConfig, default_trial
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

        video = check_output(named("--video", check_video_path, args.video), "--video")
    if args.plot:
        plot = check_output(named("--plot", check_plot_path, args.plot), "--plot")
    rerun = rerun_output(args)
    real = None
    if args.real:
        from dloshape.cells.real import load_real_config
        from dloshape.perception.camera import StereoRig

        real = load_real_config(args.real)
        StereoRig.load(real.calibration)
    cable = cable_from_args(args)
    model = load_model(args.checkpoint or default_checkpoint())
    target, target_joints = _load_target(args.target, cable)
    method = Method.parse(args.method)
    if method.controller == "oracle" and target_joints is None:
        raise ConfigError("--method oracle needs a target with its joint configuration: a target index, not a .npy")
    mpc = MPC_PRESETS[args.controller]
    mpc = dataclasses.replace(mpc, seed=args.seed, horizon=args.horizon or mpc.horizon)
    # the end servo settles by itself (default_trial); every other method gets the gate with the hold plan
    hold_gate = TrialConfig().settle if args.controller == "hold" else None
    gate = {} if method.controller == "ends" else {"settle": hold_gate}
    config = default_trial(method, time_limit=args.time_limit, tolerance=args.tolerance, hold=args.hold,
                           latency=args.latency, noise=args.noise, interpolation=args.interpolation, mpc=mpc,
                           fast_threads=args.threads or default_threads(), precision=args.precision,
                           device=args.device, **gate)
    run = run_shape_trial(model, cable, target, config, start=args.seed, perception=args.perception == "stereo",
                          real=real, target_joints=target_joints,
                          outputs=TrialOutputs(video=video, plot=plot, progress_every=None if args.json else 1.0,
                                               rerun=rerun, rerun_spawn=args.rerun_spawn))
    result = run.result
    if args.json:
        print(as_json(result.to_dict()))
    else:
        verdict = "success" if result.success else f"failed ({result.failure})"
        print(f"{verdict}: error {100 * result.final_error_m:.2f} cm after {result.time_s:.2f} s "
              f"({result.steps} steps, MPC step {result.mpc_step_ms_mean:.0f} ms)")




def _cmd_stability(args: argparse.Namespace) -> None:
    import dataclasses

    from dloshape.experiments.stability import target_set_stability
    from dloshape.models import load_model
    from dloshape.pretrained import default_checkpoint

    cable = cable_from_args(args)
    model = load_model(args.checkpoint or default_checkpoint())
    rows = []
    for row in target_set_stability(model, cable, args.targets, args.bound, args.seed):
        rows.append(dataclasses.asdict(row))
        if not args.json:
            verdict = "locally asymptotically stable" if row.stable else "not shown stable"
            print(f"target {row.target}: min |lambda|_max = {row.spectral_radius:.4f}  ({verdict})", flush=True)
    if args.json:
        print(as_json({"cable": cable.name, "targets": rows}))
