"""``dloshape evaluate``: multi-step rollout accuracy, latency, parameters and FLOPs.

Position RMSE at horizon h (reported in cm): for every validation window, the model is rolled out
recursively for h steps from the recorded history — each prediction is fed back as input, the
recorded commands drive it — and

    RMSE_h = sqrt( mean over windows and nodes of || p_hat_i(k + h - 1) - p_i(k + h - 1) ||^2 )

where p_i is node i's position (the Euclidean error of each node, squared, averaged, rooted). For
Type 1 states only the position part enters. Latency is the median time of one forward pass at
batch 1 on the chosen device after warm-up.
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

__all__ = ["EvalResult", "check_device", "evaluate", "latency_ms", "rollout_rmse_cm"]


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
    spec = model.spec
    tc = model.checkpoint.train_config if model.checkpoint is not None else {}
    vf = val_fraction if val_fraction is not None else tc.get("val_fraction", 0.3)
    ss = split_seed if split_seed is not None else tc.get("split_seed", 0)
    windows = WindowDataset(data, spec.history, spec.state, max(horizons), split, vf, ss)
    rmse = rollout_rmse_cm(model, windows, horizons, device=device)
    params = sum(p.numel() for p in model.parameters())
    return EvalResult(rmse_cm=rmse, latency_ms=latency_ms(model, device) if timing else float("nan"), params=params,
                      flops_per_sample=count_flops(model), windows=len(windows), device=str(device))
