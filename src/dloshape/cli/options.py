"""What the commands share: argparse types, the cable, model and Rerun options, and the checks of outputs.

Bad values end as argparse's ``error: argument --x: ...``; outputs are checked before any long work starts.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dloshape.errors import ConfigError

if TYPE_CHECKING:
    from dloshape.sim.cable import CableSpec

__all__ = ["MAX_WORKERS", "SEED_MAX", "add_cable_args", "add_model_args", "add_rerun_args", "as_json",
           "cable_from_args", "check_output", "int_in", "named", "nonnegative", "positive", "rerun_output"]

MAX_WORKERS = 256  # parallel worker processes of collect, reproduce and bench collect

# Seeds are stored as HDF5 int64 attributes and journal keys: larger ones would fail at the final write.
SEED_MAX = 2**63 - 1


def int_in(lowest: int, highest: int | None = None) -> Callable[[str], int]:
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


def positive(highest: float = math.inf) -> Callable[[str], float]:
    """An argparse type: a finite number in ``(0, highest]``."""
    return _finite_in(lambda v: 0 < v <= highest, "> 0" if highest == math.inf else f"in (0, {highest:g}]")


def nonnegative(below: float = math.inf) -> Callable[[str], float]:
    """An argparse type: a finite number in ``[0, below)``."""
    return _finite_in(lambda v: 0 <= v < below, ">= 0" if below == math.inf else f"in [0, {below:g})")


def named(option: str, check: Callable[[str], Path], value: str) -> Path:
    """``check(value)``, its ConfigError prefixed with the option and the value."""
    try:
        return check(value)
    except ConfigError as exc:
        raise ConfigError(f"{option} {value}: {exc}") from None


def check_output(path: str | Path, option: str, folder: bool = False, lock: bool = False) -> Path:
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


def as_json(value: Any, indent: int | None = None) -> str:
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


def add_cable_args(p: argparse.ArgumentParser) -> None:
    """``--cable`` and the custom cable's fields that override the preset's (read by :func:`cable_from_args`)."""
    from dloshape.models.base import LIMITS

    p.add_argument("--cable", default="original", help="cable preset (see `dloshape cables`; default: %(default)s)")
    g = p.add_argument_group("custom cable (overrides the preset's fields)")
    g.add_argument("--length", type=positive(), help="length, m (> 0)")
    g.add_argument("--diameter", type=positive(), help="diameter, m (> 0, below the length)")
    g.add_argument("--mass", type=positive(), help="mass, kg (> 0)")
    g.add_argument("--segments", type=int_in(3, 200), help="simulated segments (3..200)")
    g.add_argument("--bend-stiffness", type=positive(), help="E*I, N*m^2, > 0 (the damping follows: same "
                   "retardation time)")
    g.add_argument("--nodes", type=int_in(2, LIMITS["nodes"]), help=f"observed nodes (2..{LIMITS['nodes']}; "
                   "default: the preset's)")


def cable_from_args(args: argparse.Namespace) -> CableSpec:
    """The cable of :func:`add_cable_args`' options: a preset or a mismatch cable, with the fields given."""
    import dataclasses

    from dloshape.experiments.presets import cable_named, with_stiffness

    spec = cable_named(args.cable)  # a preset, or a benchmark's mismatch cable
    overrides = {name: getattr(args, name) for name in ("length", "diameter", "mass", "segments", "bend_stiffness",
                                                          "nodes") if getattr(args, name, None) is not None}
    if overrides:
        if "bend_stiffness" in overrides:
            spec = with_stiffness(spec, overrides.pop("bend_stiffness"))
        spec = dataclasses.replace(spec, name=f"{spec.name}-custom", source="custom", **overrides)
    return spec


def add_model_args(p: argparse.ArgumentParser, history_default: int = 5) -> None:
    """The model's architecture, state type, history and sizes."""
    from dloshape.models.base import LIMITS, STATE_DIMS
    from dloshape.models.registry import MODELS

    p.add_argument("--model", default="timeseries", choices=list(MODELS), help="architecture (default: %(default)s)")
    p.add_argument("--state", default="pos", choices=list(STATE_DIMS),
                   help="pos: Type 2 (positions), pos-vel: Type 1 (positions and velocities); default %(default)s")
    p.add_argument("--history", type=int_in(1, LIMITS["history"]), default=history_default,
                   help=f"m, past steps in the input (1..{LIMITS['history']}; default: %(default)s; chain-like "
                   "models take 1)")
    p.add_argument("--hidden", type=int_in(1, LIMITS["hidden"]),
                   help=f"hidden size (1..{LIMITS['hidden']}; default: the model's own)")
    p.add_argument("--layers", type=int_in(1, LIMITS["layers"]),
                   help=f"layers (1..{LIMITS['layers']}; default: the model's own)")


def add_rerun_args(p: argparse.ArgumentParser) -> None:
    """``--rerun FILE.rrd`` and ``--rerun-spawn`` (read by :func:`rerun_output`)."""
    p.add_argument("--rerun", metavar="FILE.rrd", help="record it for the Rerun viewer: the nodes, the target, the "
                   "grippers, the error, the commands and the events over time")
    p.add_argument("--rerun-spawn", action="store_true", help="also stream it to a live Rerun viewer (needs a display)")


def rerun_output(args: argparse.Namespace) -> Path | None:
    """``--rerun FILE.rrd`` checked (name, writable, rerun-sdk installed) before any work; ``None`` if not given."""
    from dloshape.experiments.rerun_recording import check_rerun, check_rrd_path

    path = None
    if args.rerun:
        path = check_output(named("--rerun", check_rrd_path, args.rerun), "--rerun")
    if path is not None or args.rerun_spawn:
        check_rerun(path)
    return path
