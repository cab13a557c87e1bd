"""The model commands: ``train``, ``evaluate`` and ``model-info``."""

from __future__ import annotations

import argparse
import json
from typing import Any

from dloshape.cli.options import SEED_MAX, add_model_args, as_json, check_output, int_in, positive
from dloshape.errors import ConfigError

__all__ = ["add_parser"]


def add_parser(sub: Any) -> None:
    """Add ``train``, ``evaluate`` and ``model-info`` to the subcommands ``sub``."""
    from dloshape.models.base import LIMITS
    from dloshape.train import PRESETS

    p = sub.add_parser("train", help="train a dynamics model on a dataset (resumable)")
    p.add_argument("--data", required=True, help="dataset file from `dloshape collect`")
    add_model_args(p)
    p.add_argument("--preset", choices=list(PRESETS), default="quick", help="training schedule (default: "
                   "%(default)s; paper: Adam 1e-4, batch 512, 1000 epochs)")
    p.add_argument("--epochs", type=int_in(1), help="override the preset's epochs (>= 1)")
    p.add_argument("--batch-size", type=int_in(1), help="override the preset's batch size (>= 1)")
    p.add_argument("--lr", type=positive(), help="override the preset's learning rate (> 0)")
    p.add_argument("--seed", type=int_in(0, SEED_MAX), help="override the preset's seed (0..2^63 - 1)")
    p.add_argument("--checkpoint-every", type=int_in(1), help="epochs between checkpoints (>= 1)")
    p.add_argument("--device", choices=["cpu", "cuda", "auto"], help="override the device (default: auto)")
    p.add_argument("--precision", choices=["fp32", "bf16"], help="bf16: train under bfloat16 autocast (AMX / "
                   "AVX512-BF16 GEMMs; weights and optimizer stay fp32; default: fp32)")
    p.add_argument("--rollout-loss", type=int_in(1, 1000), metavar="H",
                   help="take the loss over an H-step recursive rollout, the model's own predictions fed back "
                   "(1..1000; default: 1, the one-step loss); each window costs H passes")
    p.add_argument("--patience", type=int_in(1), help="stop once the validation RMSE at h = 1 has not improved by "
                   "1 %% on its best for this many epochs in a row (>= 1; default: run every epoch)")
    p.add_argument("--init", metavar="CKPT", help="fine-tune: start from this checkpoint (same model, state, "
                   "history and node count; its sizes are taken)")
    p.add_argument("--freeze", choices=["lstm"], help="with --init: keep its LSTM layers fixed, train the head")
    p.add_argument("--renormalize", action="store_true", help="with --init: fit the normalisation to the new "
                   "data (default: keep the checkpoint's, on which its weights were learnt)")
    p.add_argument("--out", required=True, help="checkpoint file (.pt); metrics go to <out>.metrics.jsonl")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("evaluate", help="rollout RMSE, latency, params and FLOPs of a checkpoint (and baselines)")
    p.add_argument("--data", required=True, help="dataset file (its validation episodes are used)")
    p.add_argument("--checkpoint", help="checkpoint from `dloshape train` (required unless --baselines)")
    p.add_argument("--baselines", action="store_true", help="also score persistence, constant velocity and the "
                   "ridge model (m = 1, 3, 5, 7), fitted on the training episodes of the checkpoint's split")
    p.add_argument("--horizons", type=int_in(1, 1000), nargs="+", default=[1, 2, 5, 10],
                   help="rollout horizons, 1..1000 steps (default: 1 2 5 10)")
    p.add_argument("--device", default="cpu", help="device for latency and rollouts: cpu, cuda or cuda:N "
                   "(default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser("model-info", help="parameters and FLOPs of a model, without data")
    add_model_args(p)
    p.add_argument("--nodes", type=int_in(2, LIMITS["nodes"]), default=24,
                   help=f"cable nodes n, 2..{LIMITS['nodes']} (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_model_info)


def _cmd_train(args: argparse.Namespace) -> None:
    import dataclasses

    from dloshape.models import ModelSpec
    from dloshape.train import PRESETS, train

    out = check_output(args.out, "--out")
    config = PRESETS[args.preset]
    overrides = {k: getattr(args, k) for k in ("epochs", "batch_size", "lr", "seed", "device", "checkpoint_every",
                                               "init", "freeze", "precision", "rollout_loss", "patience")
                 if getattr(args, k) is not None}
    if args.init:
        from dloshape.models import load_checkpoint

        load_checkpoint(args.init)  # a broken file is named before any data is read
    if args.renormalize:
        overrides["renormalize"] = True
    config = dataclasses.replace(config, **overrides)
    spec = ModelSpec(model=args.model, state=args.state, history=args.history, hidden=args.hidden, layers=args.layers)
    result = train(args.data, spec, config, out, progress=not args.quiet)
    if result.epochs_run == 0:
        why = "stopped early before" if result.stopped_early else f"already trained for {config.epochs} epochs"
        print(f"{result.checkpoint}: {why}; nothing to do")
    else:
        print(f"{result.checkpoint}: {result.epochs_run} epochs in {result.seconds:.1f} s"
              + (f" (resumed at epoch {result.resumed_from})" if result.resumed_from else "")
              + (" (stopped early: no improvement)" if result.stopped_early else "")
              + f"; last: {json.dumps(result.final)}")


def _cmd_evaluate(args: argparse.Namespace) -> None:
    from dloshape.evaluate import EvalResult, evaluate, evaluate_baselines, split_of

    if args.checkpoint is None and not args.baselines:
        raise ConfigError("evaluate needs --checkpoint, --baselines or both")
    result = None if args.checkpoint is None else evaluate(args.data, args.checkpoint, args.horizons,
                                                           device=args.device)
    baselines: dict[str, EvalResult] = {}
    if args.baselines:
        split = {}
        if args.checkpoint is not None:  # the checkpoint's own split and state type, so the rows compare
            from dloshape.models import load_model

            model = load_model(args.checkpoint)
            vf, ss = split_of(model)
            split = {"val_fraction": vf, "split_seed": ss, "state": model.spec.state}
        baselines = evaluate_baselines(args.data, args.horizons, device=args.device, **split)  # type: ignore[arg-type]
    if args.json:
        if not args.baselines:
            print(as_json(result.to_dict()))  # type: ignore[union-attr]
        else:
            print(as_json({"checkpoint": None if result is None else result.to_dict(),
                         "baselines": {k: v.to_dict() for k, v in baselines.items()}}))
        return
    if result is not None:
        for h, v in result.rmse_cm.items():
            print(f"h = {h:>2}: position RMSE {v:.3f} cm")
        print(f"latency {result.latency_ms:.3f} ms ({result.device}, batch 1); params {result.params / 1e6:.3f} M; "
              f"FLOPs/sample {result.flops_per_sample / 1e6:.2f} M; {result.windows} windows")
    if baselines:
        print("baselines (fitted on the training episodes, scored on the same validation episodes), RMSE [cm]:")
        print(f"  {'predictor':<18} " + " ".join(f"h={h:<5}" for h in args.horizons))
        for name, r in baselines.items():
            print(f"  {name:<18} " + " ".join(f"{r.rmse_cm[h]:<7.3f}" for h in args.horizons))


def _cmd_model_info(args: argparse.Namespace) -> None:
    from dloshape.models import ModelSpec, build_model
    from dloshape.models.flops import count_flops

    model = build_model(ModelSpec(model=args.model, state=args.state, history=args.history, nodes=args.nodes,
                                  hidden=args.hidden, layers=args.layers))
    info = {"model": args.model, "state": args.state, "history": args.history, "nodes": args.nodes,
            "params": sum(p.numel() for p in model.parameters()), "flops_per_sample": count_flops(model)}
    if args.json:
        print(as_json(info))
    else:
        print(f"{args.model} ({args.state}, m = {args.history}, n = {args.nodes}): "
              f"{info['params'] / 1e6:.3f} M params, {info['flops_per_sample'] / 1e6:.2f} M FLOPs/sample")
