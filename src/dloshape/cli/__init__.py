"""The ``dloshape`` command line: thin wrappers that parse, call the package, and print.

One module per command group, each with an ``add_parser(subparsers)``: :mod:`~dloshape.cli.cables`,
:mod:`~dloshape.cli.demo`, :mod:`~dloshape.cli.data` (collect, info, export, view, import),
:mod:`~dloshape.cli.models` (train, evaluate, model-info), :mod:`~dloshape.cli.control` (control,
stability), :mod:`~dloshape.cli.calibrate`, :mod:`~dloshape.cli.reproduce` and :mod:`~dloshape.cli.bench`;
:mod:`~dloshape.cli.parser` builds the parser from them and runs a command; :mod:`~dloshape.cli.docs`
renders ``docs/cli.md`` from that parser.
"""

from __future__ import annotations

from dloshape.cli.parser import build_parser, main

__all__ = ["build_parser", "main"]
