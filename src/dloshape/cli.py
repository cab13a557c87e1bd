"""The ``dloshape`` command line: thin wrappers that parse, call the package, and print."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from dloshape.errors import DloShapeError

__all__ = ["main"]


def _cmd_cables(args: argparse.Namespace) -> None:
    from dloshape.sim import CABLES, cable_table

    if args.json:
        print(json.dumps({name: spec.to_dict() for name, spec in CABLES.items()}, indent=2))
    else:
        print(cable_table())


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

    p = sub.add_parser("bench", help="speed benchmarks, JSON output with --json")
    p.add_argument("target", choices=["sim"], help="what to benchmark")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--cable", default="original", help="cable preset (sim; default: %(default)s)")
    p.add_argument("--steps", type=int, default=600, help="control steps to time (sim; default: %(default)s)")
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
