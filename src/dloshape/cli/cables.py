"""``dloshape cables``: the cable presets with their measured first mode."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from dloshape.cli.options import as_json

__all__ = ["add_parser"]


def add_parser(sub: Any) -> None:
    """Add ``cables`` to the subcommands ``sub``."""
    p = sub.add_parser("cables", help="print the cable presets (Tables III and IV) with their measured first mode")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--no-pluck", action="store_true", help="skip the pluck that measures f1 and zeta1 (a few seconds)")
    p.set_defaults(func=_cmd_cables)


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
        print(as_json(table, indent=2))
    else:
        print(cable_table(dynamics=dynamics))
        if dynamics is not None:
            print("f1, zeta1: first out-of-plane mode, measured by a pluck at the nominal start "
                  "(dloshape.sim.modal.pluck); rings: the middle node swings past rest at least twice")
