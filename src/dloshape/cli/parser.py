"""The ``dloshape`` parser, built from each command group's ``add_parser``, and the entry point that runs it."""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import sys
from collections.abc import Sequence

from dloshape.cli import bench, cables, calibrate, control, data, demo, models, reproduce
from dloshape.errors import DloShapeError

__all__ = ["GROUPS", "build_parser", "main"]

# The command groups, in the order ``dloshape --help`` lists their commands.
GROUPS = (cables, demo, data, models, control, calibrate, reproduce, bench)


def build_parser() -> argparse.ArgumentParser:
    """The ``dloshape`` parser: every command of :data:`GROUPS`, each with its ``func`` to run."""
    from dloshape import __version__

    parser = argparse.ArgumentParser(prog="dloshape", description="Data-driven 3D shape control of cables held by "
                                     "a dual-arm robot (UR5e + RB5-850E).")
    parser.add_argument("--version", action="version", version=f"dloshape {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for group in GROUPS:
        group.add_parser(sub)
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
