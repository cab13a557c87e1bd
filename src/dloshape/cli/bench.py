"""``dloshape bench``: speed benchmarks, each with the CPU and the load average it ran under."""

from __future__ import annotations

import argparse
import json
import os
import warnings
from collections.abc import Callable
from typing import Any

from dloshape.cli.options import MAX_WORKERS, SEED_MAX, as_json, check_output, int_in
from dloshape.errors import ConfigError, DloShapeError

__all__ = ["add_parser"]


def _sim(args: argparse.Namespace) -> dict[str, Any]:
    from dloshape import bench

    return bench.bench_sim(cable=args.cable, steps=args.steps or 600, seed=args.seed)


def _collect(args: argparse.Namespace) -> dict[str, Any]:
    from dloshape import bench

    episodes = _COLLECT_EPISODES if args.episodes is None else args.episodes
    return bench.bench_collect(episodes=episodes, workers=args.workers, cable=args.cable, seed=args.seed)


def _model(args: argparse.Namespace) -> dict[str, Any]:
    from dloshape import bench

    return bench.bench_model(repeats=args.repeats)


def _mpc(args: argparse.Namespace) -> dict[str, Any]:
    from dloshape import bench

    return bench.bench_mpc(steps=args.steps or 5, checkpoint=args.checkpoint)


def _decisions(args: argparse.Namespace) -> dict[str, Any]:
    from dloshape import bench

    return bench.bench_decisions(states=args.states or 200, checkpoint=args.checkpoint, seed=args.seed)


def _train(args: argparse.Namespace) -> dict[str, Any]:
    from dloshape import bench

    episodes = bench.TRAIN_EPISODES if args.episodes is None else args.episodes
    return bench.bench_train(epochs=args.epochs or bench.TRAIN_EPOCHS, data=args.data, episodes=episodes,
                             seed=args.seed, workers=args.workers)


# The benchmarks by name, in the order ``--help`` lists them.
_BENCHES: dict[str, Callable[[argparse.Namespace], dict[str, Any]]] = {
    "sim": _sim, "collect": _collect, "model": _model, "mpc": _mpc, "decisions": _decisions, "train": _train}
# Their figures depend on the CPU's vector class: one published page per class (bench-mpc-avx2.md, ...).
_PER_ISA = ("mpc", "model", "train")
_COLLECT_EPISODES = 100  # bench collect's default


def add_parser(sub: Any) -> None:
    """Add ``bench`` to the subcommands ``sub``."""
    from dloshape.bench import TRAIN_EPISODES, TRAIN_EPOCHS

    p = sub.add_parser("bench", help="speed benchmarks, JSON output with --json")
    p.add_argument("target", choices=list(_BENCHES),
                   help="what to benchmark (decisions: the bf16 path's MPC decisions against fp32's on 200 states; "
                   "train: the bundled model's architecture and schedule trained from scratch, CPU fp32: epoch "
                   "time and the validation RMSE it reaches)")
    p.add_argument("--repeats", type=int_in(1), default=500,
                   help="timed calls per case, >= 1 (model; default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--cable", default="original", help="cable preset (sim; default: %(default)s)")
    p.add_argument("--steps", type=int_in(1), help="control steps to time, >= 1 (default: sim 600, mpc 5); "
                   "decisions: deprecated alias of --states")
    p.add_argument("--states", type=int_in(1), help="decisions: dataset states compared, >= 1 (default: 200)")
    p.add_argument("--checkpoint", help="model for the mpc benchmark (default: untrained weights; timing only) and "
                   "for decisions (default: the bundled model)")
    p.add_argument("--episodes", type=int_in(1),
                   help=f"episodes to collect, >= 1 (collect; default: {_COLLECT_EPISODES}; train without --data: "
                   f"default {TRAIN_EPISODES} of the original cable, in a temporary folder, not timed)")
    p.add_argument("--workers", type=int_in(1, MAX_WORKERS), default=2,
                   help=f"worker processes, 1..{MAX_WORKERS} (collect, and train's own dataset; default: %(default)s)")
    p.add_argument("--data", metavar="FILE.h5", help="train: the dataset to train on (its node count and rate must "
                   "be the bundled model's; default: collect one, see --episodes)")
    p.add_argument("--epochs", type=int_in(1), help=f"train: epochs to time, >= 1 (default: {TRAIN_EPOCHS})")
    p.add_argument("--seed", type=int_in(0, SEED_MAX), default=0, help="random seed, >= 0 (default: %(default)s)")
    p.add_argument("--results", metavar="DIR", help="also publish the figures, stamped with date, machine and "
                   "command, into DIR (e.g. docs/results); refused where the load average exceeds the core count "
                   "before or after the run")
    p.add_argument("--allow-busy", action="store_true", help="publish (--results) even from a busy machine; "
                   "the stamp then says so")
    p.set_defaults(func=_cmd_bench)


def _refuse_busy(load: float | None, when: str) -> None:
    """A one-line refusal to publish timings from a busy machine (``--allow-busy`` overrides it)."""
    from dloshape.results import busy

    if busy(load):
        raise DloShapeError(f"--results: the machine is busy (load average {load:.2f} on {os.cpu_count()} cores "
                            f"{when}): timings taken under load are not comparable; publish anyway with "
                            "--allow-busy, which says so in the stamp")


def _cmd_bench(args: argparse.Namespace) -> None:
    from dloshape.results import conditions, load_average

    if args.states is not None and args.target != "decisions":
        raise ConfigError("--states: only with bench decisions (it counts the states compared)")
    for option, value in (("--data", args.data), ("--epochs", args.epochs)):
        if value is not None and args.target != "train":
            raise ConfigError(f"{option}: only with bench train")
    if args.target == "train" and args.checkpoint is not None:
        raise ConfigError("bench train: no --checkpoint; it trains the bundled model's architecture from scratch")
    if args.target == "train" and args.data is not None and args.episodes is not None:
        raise ConfigError("bench train: --episodes counts the episodes it collects; with --data it collects none")
    if args.target == "decisions" and args.steps is not None:
        if args.states is not None:
            raise ConfigError("bench decisions: give --states alone (--steps is its deprecated alias)")
        warnings.warn("bench decisions --steps is deprecated: it counts states; use --states", FutureWarning,
                      stacklevel=1)
        args.states = args.steps
    if args.allow_busy and not args.results:
        raise DloShapeError("--allow-busy: only with --results (it lets a busy machine publish)")
    if args.results:
        check_output(args.results, "--results", folder=True)
    before = load_average()
    if args.results and not args.allow_busy:
        _refuse_busy(before, "before the run")
    result = _BENCHES[args.target](args)
    if args.target in ("model", "mpc", "decisions"):  # which kernel the timings are of, and where it came from
        from dloshape.models.native import describe

        result["kernel"] = describe()
    result["conditions"] = conditions(before, load_average())  # every bench: CPU, load before and after
    if args.json:
        print(as_json(result))
    else:
        for key, value in result.items():
            print(f"{key}: {value}")
    if args.results:
        from dloshape.results import isa_class, publish

        name = f"bench-{args.target}-{isa_class()}" if args.target in _PER_ISA else f"bench-{args.target}"
        load = result["conditions"]
        if not args.allow_busy:
            _refuse_busy(load["load_average_after"], "after the run; the figures above are not published")
        warning = ""
        if load["busy"]:
            warning = (f"Published from a busy machine (--allow-busy): load average {load['load_average_before']:.2f} "
                       f"before, {load['load_average_after']:.2f} after, on {load['cores']} cores; not comparable "
                       "with a quiet run")
        md = f"# `dloshape bench {args.target}`\n\n```json\n{json.dumps(result, indent=1)}\n```\n"
        print(f"published: {publish(md, name, args.results, warning=warning)}")
