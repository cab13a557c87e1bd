"""``dloshape demo``: the main job on built-in defaults, or the scripted arm motion."""

from __future__ import annotations

import argparse
from typing import Any

from dloshape.cli.options import check_output, positive

__all__ = ["add_parser"]


def add_parser(sub: Any) -> None:
    """Add ``demo`` to the subcommands ``sub``."""
    from dloshape.demo import DEMO_METHOD, DEMO_METHODS, DEMO_TIME_LIMIT

    p = sub.add_parser("demo", help="run the main job on built-in defaults and write results to ./dloshape-demo/")
    p.add_argument("--out", default="dloshape-demo", help="output folder (default: %(default)s)")
    p.add_argument("--method", default=DEMO_METHOD, choices=DEMO_METHODS,
                   help="controller: ends (the end servo, no model), or the bundled model's MPC, + online learning "
                   "(default: %(default)s)")
    p.add_argument("--time-limit", type=positive(), default=DEMO_TIME_LIMIT,
                   help="seconds of simulated time, > 0 (default: %(default)s)")
    p.add_argument("--checkpoint", help="model (default: the bundled pretrained model)")
    p.add_argument("--scripted", action="store_true", help="run the scripted arm motion instead (no model)")
    p.add_argument("--duration", type=positive(), default=6.0,
                   help="scripted: simulated seconds, at least 4 control periods (0.2 s; default: %(default)s)")
    p.add_argument("--cable", default="original", help="scripted: cable preset (default: %(default)s)")
    p.add_argument("--no-video", action="store_true", help="write only the picture")
    p.set_defaults(func=_cmd_demo)


def _cmd_demo(args: argparse.Namespace) -> None:
    from dloshape.demo import run_control_demo, run_demo

    out = check_output(args.out, "--out", folder=True)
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
