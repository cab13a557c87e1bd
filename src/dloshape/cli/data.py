"""The dataset commands: ``collect``, ``info``, ``export``, ``view`` and ``import``."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from dloshape.cli.options import (
    MAX_WORKERS,
    SEED_MAX,
    add_cable_args,
    add_rerun_args,
    as_json,
    cable_from_args,
    check_output,
    int_in,
    positive,
    rerun_output,
)
from dloshape.errors import ConfigError, DloShapeError

__all__ = ["add_parser"]


def add_parser(sub: Any) -> None:
    """Add ``collect``, ``info``, ``export``, ``view`` and ``import`` to the subcommands ``sub``."""
    from dloshape.data.collect import CollectConfig

    # The defaults of the options below are the dataclass's own.
    collect = SimpleNamespace(**{f.name: f.default for f in dataclasses.fields(CollectConfig)})

    p = sub.add_parser("collect", help="record random dual-arm trajectories into an HDF5 dataset (resumable)")
    add_cable_args(p)
    p.add_argument("--episodes", type=int_in(1), default=collect.episodes, help="number of episodes, >= 1 (default: "
                   "%(default)s)")
    p.add_argument("--duration", type=positive(), default=collect.duration,
                   help="seconds per episode: at least 2 frames, and duration * fps a whole number (default: "
                   "%(default)s)")
    p.add_argument("--fps", type=positive(), default=None,
                   help=f"frames per second, > 0; 1/fps a multiple of the physics step (default: {collect.fps:g}; "
                   "with --real, the cell's rate)")
    p.add_argument("--seed", type=int_in(0, SEED_MAX), default=collect.seed,
                   help="root seed, 0..2^63 - 1 (default: %(default)s)")
    p.add_argument("--workers", type=int_in(1, MAX_WORKERS), default=None,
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
    p.add_argument("--episodes", type=int_in(0), nargs="+", metavar="K",
                   help="episodes to export, >= 0 (default: all)")
    p.set_defaults(func=_cmd_export)

    p = sub.add_parser("view", help="record a dataset episode for the Rerun viewer")
    p.add_argument("file", help="dataset file (.h5)")
    p.add_argument("--episode", type=int_in(0), default=0, help="episode, in file order, >= 0 (default: %(default)s)")
    add_rerun_args(p)
    p.set_defaults(func=_cmd_view)

    p = sub.add_parser("import", help="turn ROS 2 bags (one episode each) into a dataset")
    p.add_argument("bags", nargs="+", metavar="BAG", help="bag folders, or folders of them")
    p.add_argument("--topics", nargs=3, metavar=("JOINTS", "NODES", "COMMANDS"),
                   default=["/joint_states", "/cable/nodes", "/velocity_controller/commands"],
                   help="sensor_msgs/JointState, sensor_msgs/PointCloud2 and std_msgs/Float64MultiArray topics "
                   "(default: %(default)s)")
    p.add_argument("--cable", help="the cable in the bags (default: the one an exported bag names)")
    p.add_argument("--fps", type=positive(), default=None, help="the rate the node clouds keep, > 0 (default: the "
                   "exported bag's, else measured)")
    p.add_argument("--out", required=True, help="dataset file to write (.h5)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_import)


def _cmd_collect(args: argparse.Namespace) -> None:
    from dloshape.data.collect import CollectConfig, collect

    cable = cable_from_args(args)
    if args.dry_run and not args.real:
        raise ConfigError("--dry-run rehearses a real collection: give it --real CONFIG")
    if args.real:
        _collect_real(args, cable)
        return
    config = CollectConfig(cable=cable, episodes=args.episodes, duration=args.duration,
                           fps=args.fps if args.fps is not None else CollectConfig.fps, seed=args.seed)
    out = check_output(args.out or f"data/{cable.name}.h5", "--out")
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
    out = check_output(args.out or f"data/{cable.name}_{'dryrun' if args.dry_run else 'real'}.h5", "--out")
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
        print(as_json({**info.to_dict(), "node_speed_m_s": speeds, "command_bound": bound}))
        return
    cable = info.cable_fields()
    print(f"{info.path}: dloshape dataset, format {info.format_version}")
    print(f"  cable     {cable['name']}: {cable['length'] * 100:.1f} cm, {cable['diameter'] * 100:.2f} cm, "
          f"{cable['mass']:.3f} kg, n = {info.nodes}")
    print(f"  episodes  {info.episodes} x {info.duration_s:g} s at {info.fps:g} fps = {info.frames} frames")
    print(f"  seed      {info.seed}; dropped attempts {info.dropped or 'none'}")
    print(f"  motion    joint speeds within {bound} rad/s; node speed median {100 * speeds['median']:.1f} cm/s, "
          f"95th percentile {100 * speeds['p95']:.1f} cm/s, max {100 * speeds['max']:.1f} cm/s")
    print(f"  made by   dloshape {info.package_version} on {info.created}")


def _cmd_export(args: argparse.Namespace) -> None:
    from dloshape.data.rosbag import export_rosbag
    from dloshape.data.store import read_info

    out = check_output(args.rosbag, "--rosbag", folder=True)
    info = read_info(args.file)  # the dataset is checked before anything is written
    for k in args.episodes or []:
        if k >= info.episodes:
            raise ConfigError(f"--episodes {k}: {args.file} has episodes 0..{info.episodes - 1}")
    bags = export_rosbag(args.file, out, args.episodes)
    print(f"wrote {len(bags)} ROS 2 bag{'s' * (len(bags) != 1)} to {out}/ (one per episode, {info.fps:g} Hz)")


def _cmd_view(args: argparse.Namespace) -> None:
    from dloshape.data.store import load_episodes, read_info
    from dloshape.experiments.rerun_recording import RerunRecorder
    from dloshape.sim.env import DualArmCableEnv

    if not (args.rerun or args.rerun_spawn):
        raise ConfigError("view needs --rerun FILE.rrd or --rerun-spawn")
    rerun = rerun_output(args)
    info = read_info(args.file)
    if args.episode >= info.episodes:
        raise ConfigError(f"--episode {args.episode}: {args.file} has episodes 0..{info.episodes - 1}")
    cable = info.cable_spec()
    episode = load_episodes(args.file)[args.episode]
    grippers = DualArmCableEnv(cable).grip_positions_at(episode["joint_positions"])
    with RerunRecorder(f"{Path(args.file).name} episode {args.episode}", rerun, spawn=args.rerun_spawn) as recorder:
        for t, (positions, time_s) in enumerate(zip(episode["positions"], episode["time"], strict=True)):
            recorder.frame(t, float(time_s), positions, grippers=grippers[t], command=episode["commands"][t])
        recorder.event(f"episode {args.episode}: {len(episode['time'])} frames at {info.fps:g} fps")
    if rerun is not None:
        print(f"wrote {rerun}: episode {args.episode} of {args.file} ({len(episode['time'])} frames); open it with "
              f"`rerun {rerun}`")


def _cmd_import(args: argparse.Namespace) -> None:
    from dloshape.data.rosbag import BagTopics, import_rosbag

    if Path(args.out).suffix.lower() not in (".h5", ".hdf5"):
        raise ConfigError(f"--out {args.out}: a dataset file ends in .h5")
    out = check_output(args.out, "--out")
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
