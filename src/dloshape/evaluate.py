"""``dloshape evaluate``: multi-step rollout accuracy, latency, parameters and FLOPs.

Position RMSE at horizon h (reported in cm): for every validation window, the model is rolled out
recursively for h steps from the recorded history — each prediction is fed back as input, the
recorded commands drive it — and

    RMSE_h = sqrt( mean over windows and nodes of || p_hat_i(k + h - 1) - p_i(k + h - 1) ||^2 )

where p_i is node i's position (the Euclidean error of each node, squared, averaged, rooted). For
Type 1 states only the position part enters. Latency is the median time of one forward pass at
batch 1 on the chosen device after warm-up.

Baselines (:mod:`dloshape.models.baselines`: persistence, constant velocity, the ridge model) are
predictors behind the same interface: :func:`evaluate_baselines` fits them on the training episodes
of the same split and scores them with the same function, on the same validation episodes.
"""

from __future__ import annotations

import math
import statistics
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from dloshape.data.windows import WindowDataset
from dloshape.models.base import N_COMMANDS, DynamicsModel
from dloshape.models.checkpoint import load_model
from dloshape.models.flops import count_flops
from dloshape.runtime import check_device

__all__ = ["BASELINE_HISTORIES", "EvalResult", "check_device", "evaluate", "evaluate_baselines", "latency_ms",
           "rollout_rmse_cm", "score"]

# The ridge model's histories in ``--baselines``: those of the Type 2 rows of Table I.
BASELINE_HISTORIES = (1, 3, 5, 7)


@dataclass
class EvalResult:
    rmse_cm: dict[int, float]
    latency_ms: float
    params: int
    flops_per_sample: int
    windows: int
    device: str

    def to_dict(self) -> dict[str, Any]:
        return {"rmse_cm": {str(h): v for h, v in self.rmse_cm.items()}, "latency_ms": self.latency_ms,
                "params": self.params, "flops_per_sample": self.flops_per_sample, "windows": self.windows,
                "device": self.device}


def rollout_rmse_cm(model: DynamicsModel, data: WindowDataset, horizons: list[int], batch_size: int = 2048,
                    device: torch.device | str = "cpu") -> dict[int, float]:
    """Position RMSE (cm) at each horizon by recursive rollout over every window of ``data``.

    Raises:
        ConfigError: An empty list of horizons, or a horizon that is not an integer >= 1.
    """
    check_horizons(horizons)
    h_max = max(horizons)
    if data.horizon < h_max:
        raise ValueError(f"the windows have horizon {data.horizon}, need {h_max}")
    sq = torch.zeros(h_max, dtype=torch.float64)
    count = 0
    model.eval()
    with torch.inference_mode():
        for batch in data.batches(batch_size, shuffle=False):
            s, u, y = (batch[k].to(device) for k in ("states", "commands", "targets"))
            pred = model.rollout(s, u, h_max)  # (B, H, N, D)
            err = (pred[..., :3] - y[:, :h_max, :, :3]).pow(2).sum(-1).mean(-1)  # (B, H), mean over nodes
            sq += err.double().sum(0).cpu()
            count += len(s)
    return {h: 100 * math.sqrt(float(sq[h - 1]) / count) for h in horizons}


def latency_ms(model: DynamicsModel, device: torch.device | str = "cpu", repeats: int = 300, warmup: int = 30,
               fn: Any = None) -> float:
    """Median milliseconds of one forward pass at batch 1 (``repeats`` >= 1 timed calls)."""
    if repeats < 1 or warmup < 0:
        from dloshape.errors import ConfigError

        raise ConfigError(f"latency needs repeats >= 1 and warmup >= 0, got {repeats} and {warmup}")
    spec = model.spec
    states = torch.randn(1, spec.history, spec.nodes, spec.dim, device=device)
    commands = torch.randn(1, spec.history, N_COMMANDS, device=device)
    call = fn or model
    times = []
    with torch.inference_mode():
        for i in range(warmup + repeats):
            if str(device).startswith("cuda"):
                torch.cuda.synchronize()
            t0 = time.perf_counter()
            call(states, commands)
            if str(device).startswith("cuda"):
                torch.cuda.synchronize()
            if i >= warmup:
                times.append(time.perf_counter() - t0)
    return 1000 * statistics.median(times)


def check_horizons(horizons: list[int]) -> None:
    """Refuse an empty list or a horizon below 1 (h = 0 or -1 would index the rollout from its end)."""
    from dloshape.errors import ConfigError

    if not horizons:
        raise ConfigError("horizons must not be empty")
    bad = [h for h in horizons if isinstance(h, bool) or not isinstance(h, int) or h < 1]
    if bad:
        raise ConfigError(f"horizons must be integers >= 1, got {', '.join(map(repr, bad))}")
    if max(horizons) > 1000:
        raise ConfigError(f"horizons must be <= 1000 steps, got {max(horizons)}")


def evaluate(data: str | Path, checkpoint: str | Path, horizons: list[int], device: str = "cpu",
             split: str = "val", val_fraction: float | None = None, split_seed: int | None = None,
             timing: bool = True) -> EvalResult:
    """Evaluate a checkpoint on the validation episodes of ``data`` (the same split it trained with).

    ``timing=False`` skips the batch-1 latency measurement (``latency_ms`` is then NaN).
    """
    from dloshape.data.store import read_info

    check_horizons(horizons)  # before any loading (rollout_rmse_cm checks again for direct callers)
    check_device(device)
    info = read_info(data)
    # Refuses data of another node count or rate, naming the mismatch; both state types are in every file.
    model = load_model(checkpoint, nodes=info.nodes, device=device, fps=info.fps)
    vf, ss = split_of(model)
    return score(model, data, horizons, device, split, val_fraction if val_fraction is not None else vf,
                 split_seed if split_seed is not None else ss, timing)


def split_of(model: DynamicsModel) -> tuple[float, int]:
    """The (val_fraction, split_seed) a checkpoint was trained with (the defaults when it does not say)."""
    tc = model.checkpoint.train_config if model.checkpoint is not None else {}
    return float(tc.get("val_fraction", 0.3)), int(tc.get("split_seed", 0))


def score(model: DynamicsModel, data: str | Path, horizons: list[int], device: str = "cpu", split: str = "val",
          val_fraction: float = 0.3, split_seed: int = 0, timing: bool = True) -> EvalResult:
    """Rollout RMSE (and latency, parameters, FLOPs) of a ready model on one split of ``data``.

    The one scoring path of trained checkpoints and fitted baselines alike.
    """
    spec = model.spec
    windows = WindowDataset(data, spec.history, spec.state, max(horizons), split, val_fraction, split_seed)
    model.to(device)
    rmse = rollout_rmse_cm(model, windows, horizons, device=device)
    params = sum(p.numel() for p in model.parameters())
    return EvalResult(rmse_cm=rmse, latency_ms=latency_ms(model, device) if timing else float("nan"), params=params,
                      flops_per_sample=count_flops(model), windows=len(windows), device=str(device))


def baseline_names(histories: tuple[int, ...] = BASELINE_HISTORIES) -> list[tuple[str, int | None]]:
    """(baseline, history) pairs of ``--baselines``: persistence, constant velocity, ridge at each history."""
    return [("persistence", None), ("constant-velocity", None), *(("ridge", m) for m in histories)]


def baseline_row_name(baseline: str, history: int | None) -> str:
    """``persistence``, ``constant-velocity``, ``ridge_m5``: a baseline's row name."""
    return baseline if history is None else f"{baseline}_m{history}"


def evaluate_baselines(data: str | Path, horizons: list[int], device: str = "cpu", state: str = "pos",
                       histories: tuple[int, ...] = BASELINE_HISTORIES, val_fraction: float = 0.3,
                       split_seed: int = 0, timing: bool = True,
                       which: list[tuple[str, int | None]] | None = None) -> dict[str, EvalResult]:
    """Fit every baseline on the training episodes of ``data`` and score it on the validation ones.

    Args:
        data: Dataset file.
        horizons: Rollout horizons (steps).
        device: Where the rollouts run.
        state: ``pos`` (Type 2) or ``pos-vel`` (Type 1): what the predictors see (positions are scored).
        histories: The ridge model's histories m.
        val_fraction: Share of validation episodes (a checkpoint's own, to score beside it).
        split_seed: Seed of the episode split.
        timing: Measure the batch-1 latency.
        which: (baseline, history) pairs instead of :func:`baseline_names` of ``histories``.

    Returns:
        Row name (``persistence``, ``constant-velocity``, ``ridge_m<m>``) -> its result.
    """
    from dloshape.data.store import read_info
    from dloshape.models.base import Normalization
    from dloshape.models.baselines import baseline_spec, fit_baseline

    check_horizons(horizons)
    check_device(device)
    nodes = read_info(data).nodes
    results: dict[str, EvalResult] = {}
    norm: Normalization | None = None
    for name, history in which if which is not None else baseline_names(histories):
        spec = baseline_spec(name, state, history, nodes)
        batches = None
        if name == "ridge":
            train_set = WindowDataset(data, spec.history, state, 1, "train", val_fraction, split_seed)
            if norm is None:  # the statistics of the training episodes, as a model's (the same for every m)
                norm = Normalization.fit(train_set.states.numpy(), train_set.commands.numpy())
            batches = train_set.batches(8192, shuffle=False)
        model = fit_baseline(spec, batches, norm)
        results[baseline_row_name(name, history)] = score(model, data, horizons, device, "val", val_fraction,
                                                          split_seed, timing)
    return results
