"""``dloshape reproduce``: re-run a table of the paper (resumable) and write it beside the paper's."""

from __future__ import annotations

import argparse
from typing import Any

from dloshape.cli.options import MAX_WORKERS, check_output, int_in

__all__ = ["add_parser"]


def add_parser(sub: Any) -> None:
    """Add ``reproduce`` to the subcommands ``sub``."""
    from dloshape.experiments.presets import TABLE1_PRESETS, TABLE2_PRESETS, TABLE3_PRESETS, TABLE4_PRESETS
    from dloshape.experiments.reproduce import TABLES

    p = sub.add_parser("reproduce", help="re-run a table of the paper (resumable) and write it beside the paper's")
    p.add_argument("table", choices=TABLES,
                   help="which table (table4: Table IV's protocol in the simulator with stereo perception in the "
                   "loop; interpolation: index vs arc-length on the n = 28 and n = 12 cables; online: how much "
                   "online learning changes the predictions within a trial, at several learning rates; finetune: "
                   "a model of another hose fine-tuned on 160 episodes against one trained from scratch on them)")
    p.add_argument("--preset", choices=list(dict.fromkeys([*TABLE1_PRESETS, *TABLE2_PRESETS, *TABLE3_PRESETS,
                                                           *TABLE4_PRESETS])),
                   default="quick", help="size and protocol (default: %(default)s). table1: standard: 1000 episodes, "
                   "Type 2 at m = 1, 3, 5, 7 with 3 seeds each under one early-stopping rule, beside the baselines. "
                   "table3: paper: targets from the "
                   "held-out frames of data/<cable>.h5, home starts; near: the paper's sizes on generated targets; "
                   "hard: targets further away; peer: Yu et al.'s e = 1.8 cm held 1 s, every controller (MPC in bf16), "
                   "on the original cable (peer-shorter: on the shorter one; peer-h10: its MPC row with H = 10; "
                   "peer-hold: the MPC's default plan on the six cables, beside the oracle; peer-ends: the end servo, "
                   "the default controller, on the six cables and the five mismatch cables, beside the oracle); "
                   "realtime: paper with a one-step measurement delay and 3 mm node noise; quick-bf16: quick with "
                   "the MPC's model in bfloat16 (quick-bf16-checked: with precision bf16-checked); "
                   "mismatch: cables the model was not trained on")
    p.add_argument("--data", help="table3 paper: the folder of <cable>.h5 datasets its targets come from "
                   "(default: data)")
    p.add_argument("--out", help="output folder (default: runs/<table>-<preset>)")
    p.add_argument("--workers", type=int_in(1, MAX_WORKERS), default=2,
                   help=f"parallel workers, 1..{MAX_WORKERS} (default: %(default)s)")
    p.add_argument("--backend", choices=["processes", "ray"], default="processes", help="table3: where trials run")
    p.add_argument("--checkpoint", help="table3: the model (default: the bundled pretrained model); table4: a "
                   "model of the real cables (n = 7), required")
    p.add_argument("--cable", help="online: the cable to replay (default: shorter)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--results", metavar="DIR", help="also publish the table, stamped with date, machine and command, "
                   "into DIR (default: docs/results/ of a checkout when --out is the default)")
    p.set_defaults(func=_cmd_reproduce)


def _cmd_reproduce(args: argparse.Namespace) -> None:
    from dloshape.experiments.reproduce import check_options, reproduce
    from dloshape.locks import output_lock
    from dloshape.results import default_results_dir, publish

    check_options(args.table, args.checkpoint, args.cable, args.data)

    out = check_output(args.out or f"runs/{args.table}-{args.preset}", "--out", folder=True, lock=True)
    if args.results:
        check_output(args.results, "--results", folder=True)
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
