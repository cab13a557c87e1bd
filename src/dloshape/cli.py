"""The ``dloshape`` command line: thin wrappers that parse, call the package, and print."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING

from dloshape.errors import DloShapeError

if TYPE_CHECKING:
    from dloshape.sim.cable import CableSpec

__all__ = ["main"]


def _cmd_cables(args: argparse.Namespace) -> None:
    from dloshape.sim import CABLES, cable_table

    if args.json:
        print(json.dumps({name: spec.to_dict() for name, spec in CABLES.items()}, indent=2))
    else:
        print(cable_table())


def _cable_from_args(args: argparse.Namespace) -> CableSpec:
    import dataclasses

    from dloshape.errors import ConfigError
    from dloshape.sim import CABLES

    if args.cable not in CABLES:
        raise ConfigError(f"unknown cable preset {args.cable!r}; choose one of {', '.join(CABLES)}")
    spec = CABLES[args.cable]
    overrides = {name: getattr(args, name) for name in ("length", "diameter", "mass", "segments", "bend_stiffness",
                                                          "nodes") if getattr(args, name, None) is not None}
    if overrides:
        spec = dataclasses.replace(spec, name=f"{spec.name}-custom", source="custom", **overrides)
    return spec


def _add_cable_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cable", default="original", help="cable preset (see `dloshape cables`; default: %(default)s)")
    g = p.add_argument_group("custom cable (overrides the preset's fields)")
    g.add_argument("--length", type=float, help="length, m")
    g.add_argument("--diameter", type=float, help="diameter, m")
    g.add_argument("--mass", type=float, help="mass, kg")
    g.add_argument("--segments", type=int, help="simulated segments")
    g.add_argument("--bend-stiffness", type=float, help="E*I, N*m^2")
    g.add_argument("--nodes", type=int, help="observed nodes (default: one per segment)")


def _cmd_collect(args: argparse.Namespace) -> None:
    from dloshape.data.collect import CollectConfig, collect

    cable = _cable_from_args(args)
    config = CollectConfig(cable=cable, episodes=args.episodes, duration=args.duration, fps=args.fps, seed=args.seed)
    out = args.out or f"data/{cable.name}.h5"
    result = collect(config, out, workers=args.workers, backend=args.backend, address=args.address,
                     progress=not args.quiet, overwrite=args.overwrite)
    if result.collected_now == 0 and result.resumed == result.episodes:
        print(f"{result.path}: already complete ({result.episodes} episodes); nothing to do")
        return
    rate = result.collected_now / result.seconds if result.seconds > 0 else float("nan")
    print(f"{result.path}: {result.episodes} episodes ({result.collected_now} now, {result.resumed} resumed) "
          f"in {result.seconds:.1f} s ({rate:.2f} episodes/s); dropped attempts: {result.dropped or 'none'}")


def _cmd_info(args: argparse.Namespace) -> None:
    from dloshape.data.store import read_info

    info = read_info(args.file)
    if args.json:
        print(json.dumps(info.to_dict()))
        return
    cable = info.cable
    print(f"{info.path}: dloshape dataset, format {info.format_version}")
    print(f"  cable     {cable['name']}: {cable['length'] * 100:.1f} cm, {cable['diameter'] * 100:.2f} cm, "
          f"{cable['mass']:.3f} kg, n = {info.nodes}")
    print(f"  episodes  {info.episodes} x {info.duration_s:g} s at {info.fps:g} fps = {info.frames} frames")
    print(f"  seed      {info.seed}; dropped attempts {info.dropped or 'none'}")
    print(f"  made by   dloshape {info.package_version} on {info.created}")


def _cmd_demo(args: argparse.Namespace) -> None:
    from dloshape.demo import run_demo

    print(f"dloshape demo: scripted dual-arm motion with the {args.cable!r} cable, {args.duration:.0f} s")
    result = run_demo(out=args.out, duration=args.duration, cable=args.cable, video=not args.no_video)
    for key, value in result.items():
        print(f"  {key}: {value}")


def _cmd_bench(args: argparse.Namespace) -> None:
    from dloshape import bench

    if args.target == "sim":
        result = bench.bench_sim(cable=args.cable, steps=args.steps, seed=args.seed)
    elif args.target == "collect":
        result = bench.bench_collect(episodes=args.episodes, workers=args.workers, cable=args.cable, seed=args.seed)
    else:  # argparse restricts the choices
        raise DloShapeError(f"unknown benchmark {args.target!r}")
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key}: {value}")


def build_parser() -> argparse.ArgumentParser:
    from dloshape import __version__

    parser = argparse.ArgumentParser(prog="dloshape", description="Data-driven 3D shape control of cables held by "
                                     "a dual-arm robot (UR5e + RB5-850E).")
    parser.add_argument("--version", action="version", version=f"dloshape {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("cables", help="print the cable presets (Tables III and IV) as a table")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=_cmd_cables)

    p = sub.add_parser("demo", help="run the main job on built-in defaults and write results to ./dloshape-demo/")
    p.add_argument("--out", default="dloshape-demo", help="output folder (default: %(default)s)")
    p.add_argument("--duration", type=float, default=6.0, help="simulated seconds (default: %(default)s)")
    p.add_argument("--cable", default="original", help="cable preset (default: %(default)s)")
    p.add_argument("--no-video", action="store_true", help="write only the picture")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("collect", help="record random dual-arm trajectories into an HDF5 dataset (resumable)")
    _add_cable_args(p)
    p.add_argument("--episodes", type=int, default=1000, help="number of episodes (default: %(default)s)")
    p.add_argument("--duration", type=float, default=9.0, help="seconds per episode (default: %(default)s)")
    p.add_argument("--fps", type=float, default=20.0, help="frames per second (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="root seed (default: %(default)s)")
    p.add_argument("--workers", type=int, default=2, help="parallel workers (default: %(default)s)")
    p.add_argument("--backend", choices=["processes", "ray"], default="processes", help="where episodes run")
    p.add_argument("--address", help="Ray cluster address (default: start a local Ray instance)")
    p.add_argument("--out", help="output file (default: data/<cable>.h5)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_collect)

    p = sub.add_parser("info", help="summarise a dataset file")
    p.add_argument("file", help="dataset file (.h5)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser("bench", help="speed benchmarks, JSON output with --json")
    p.add_argument("target", choices=["sim", "collect"], help="what to benchmark")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--cable", default="original", help="cable preset (sim; default: %(default)s)")
    p.add_argument("--steps", type=int, default=600, help="control steps to time (sim; default: %(default)s)")
    p.add_argument("--episodes", type=int, default=100, help="episodes to collect (collect; default: %(default)s)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (collect; default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    p.set_defaults(func=_cmd_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``dloshape`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        args.func(args)
    except DloShapeError as exc:
        print(f"dloshape: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dloshape: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
