"""One training loop for every model (``dloshape train``).

Loss: RMSE between the predicted and the true normalised change of state, one step ahead (the
paper's RMSE loss; normalisation keeps positions and velocities on one scale). With
``rollout_loss = H > 1`` the loss is instead taken over an H-step recursive rollout, the model's own
predictions fed back (see :func:`rollout_loss`). Adam, fixed learning rate, no dropout, no
augmentation; 7:3 split by episode with a fixed seed. Early stopping (``patience``) is off unless
asked for: training then stops once the validation RMSE at h = 1 has not improved on its best by
more than ``min_delta`` (relative) for ``patience`` epochs in a row; the last weights are kept.
Every epoch appends a row to ``<out>.metrics.jsonl`` (``seconds``: the whole epoch;
``train_seconds``: its pass over the training windows alone, without the validation); a checkpoint
with the optimizer state is written atomically every ``checkpoint_every`` epochs and at the end, and
training resumes from it.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from dloshape.data.windows import WindowDataset
from dloshape.errors import ConfigError, DataError
from dloshape.locks import output_lock, resolved_output
from dloshape.models.base import DynamicsModel, ModelSpec, Normalization
from dloshape.models.checkpoint import CheckpointInfo, check_pairing, checked_weights, load_checkpoint, save_checkpoint
from dloshape.models.registry import build_model
from dloshape.runtime import interrupts_deferred, torch_threads

__all__ = ["PRESETS", "TrainConfig", "TrainResult", "one_step_loss", "position_rmse", "rollout_loss", "train"]


@dataclass(frozen=True)
class TrainConfig:
    """Training settings.

    Attributes:
        epochs: Passes over the training windows.
        batch_size: Windows per step.
        lr: Adam learning rate (fixed).
        seed: Seed of the initial weights and the shuffling (>= 0).
        val_fraction: Share of episodes held out for validation.
        split_seed: Seed of the episode split.
        checkpoint_every: Epochs between checkpoints.
        device: ``"cpu"``, ``"cuda"`` or ``"auto"`` (CUDA when available).
        threads: CPU threads for PyTorch (0: PyTorch's default).
        init: A checkpoint to start from (fine-tuning): the same model, state type, history and node
            count; its hidden size and layers are taken.
        freeze: ``"lstm"``: keep the initial checkpoint's LSTM layers fixed and train the rest (the
            head); ``None``: train everything.
        renormalize: Fit the normalisation to the new data instead of keeping the initial
            checkpoint's. Kept by default: the initial weights were learnt on that scaling, and with
            frozen layers a new scaling would feed them inputs they never saw.
        precision: ``fp32``, or ``bf16``: the forward and backward passes under bfloat16 autocast
            (oneDNN's AMX / AVX512-BF16 GEMMs on CPUs that have them), weights, optimizer and the
            loss in float32.
        rollout_loss: H, the steps of the recursive rollout the loss is taken over (1: the one-step
            loss). Each window then costs H forward and backward passes.
        patience: Stop after this many epochs in a row without an improvement of the validation
            RMSE at h = 1 (``None``: run every epoch).
        min_delta: The relative decrease of that RMSE below its best that counts as an improvement.
    """

    epochs: int = 1000
    batch_size: int = 512
    lr: float = 1e-4
    seed: int = 0
    val_fraction: float = 0.3
    split_seed: int = 0
    checkpoint_every: int = 10
    device: str = "auto"
    threads: int = 0
    init: str | None = None
    freeze: str | None = None
    renormalize: bool = False
    precision: str = "fp32"
    rollout_loss: int = 1
    patience: int | None = None
    min_delta: float = 0.01

    def __post_init__(self) -> None:
        for name, value, highest in (("rollout_loss", self.rollout_loss, 1000), ("patience", self.patience, 10**6)):
            if value is not None and (isinstance(value, bool) or not isinstance(value, int)
                                      or not 1 <= value <= highest):
                raise ConfigError(f"{name} must be an integer in 1..{highest}, got {value!r}")
        if not (0 <= self.min_delta < 1):
            raise ConfigError(f"min_delta must be in [0, 1), got {self.min_delta}")
        if self.precision not in ("fp32", "bf16"):
            raise ConfigError(f"precision must be fp32 or bf16, got {self.precision!r}")
        if self.freeze not in (None, "lstm"):
            raise ConfigError(f"freeze must be 'lstm' or nothing, got {self.freeze!r}")
        if (self.freeze or self.renormalize) and self.init is None:
            raise ConfigError("freeze and renormalize apply to a model started from --init")
        if self.epochs < 1 or self.batch_size < 1 or self.checkpoint_every < 1:
            raise ConfigError("epochs, batch_size and checkpoint_every must be >= 1")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed must be an integer >= 0, got {self.seed!r}")
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise ConfigError(f"lr must be a positive number, got {self.lr}")
        if self.device not in ("cpu", "cuda", "auto"):
            raise ConfigError(f"device must be cpu, cuda or auto, got {self.device!r}")

    def resolved_device(self) -> torch.device:
        if self.device == "auto":
            return torch.device("cuda" if torch.cuda.is_available() else "cpu")
        if self.device == "cuda" and not torch.cuda.is_available():
            raise ConfigError("device 'cuda' requested but CUDA is not available")
        return torch.device(self.device)


# One schedule that fits a 2-core laptop-class CPU (see README for timings), and the paper's.
PRESETS = {
    "quick": TrainConfig(epochs=30, batch_size=256, lr=1e-3, checkpoint_every=5),
    "paper": TrainConfig(epochs=1000, batch_size=512, lr=1e-4),
}


@dataclass
class TrainResult:
    checkpoint: Path
    epochs_run: int
    resumed_from: int
    seconds: float
    final: dict[str, float]
    stopped_early: bool = False


def one_step_loss(model: DynamicsModel, states: torch.Tensor, commands: torch.Tensor,
                  targets: torch.Tensor) -> torch.Tensor:
    """RMSE of the normalised change of state one step ahead: ``states (B, M, N, D)``,
    ``commands (B, >=M, A)``, ``targets (B, >=1, N, D)``."""
    pred = model.normalized_delta(states, commands)
    return (pred.float() - model.target_delta(states, targets[:, 0])).pow(2).mean().sqrt()


def rollout_loss(model: DynamicsModel, states: torch.Tensor, commands: torch.Tensor, targets: torch.Tensor,
                 horizon: int) -> torch.Tensor:
    """RMSE over an H-step recursive rollout, each state's error on the scale of one step's change.

    ``commands (B, M + H - 1, A)``, ``targets (B, >=H, N, D)``; the rollout feeds the model's own
    predictions back (gradients flow through them: backpropagation through the rollout), and

        loss = sqrt( mean over windows, steps i = 1..H, nodes and coordinates of ((X^_i - X_i) / sigma)^2 )

    with sigma the training set's standard deviation of one step's change (``delta_std``). At H = 1
    this is :func:`one_step_loss`: X^_1 - X_1 is sigma times the error of the normalised change.
    """
    pred = model.rollout(states, commands, horizon)  # (B, H, N, D)
    err = (pred.float() - targets[:, :horizon]) / model.delta_std
    return err.pow(2).mean().sqrt()


def position_rmse(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """sqrt(mean over samples and nodes of the squared Euclidean node error), positions only (m)."""
    err = (pred[..., :3] - target[..., :3]).pow(2).sum(-1)
    return err.mean().sqrt()


def _evaluate_one_step(model: DynamicsModel, data: WindowDataset, device: torch.device,
                       batch_size: int = 4096) -> tuple[float, float]:
    model.eval()
    total, count, sq = 0.0, 0, 0.0
    with torch.no_grad():
        for batch in data.batches(batch_size, shuffle=False):
            s, u, y = (batch[k].to(device) for k in ("states", "commands", "targets"))
            target = y[:, 0]
            pred_n = model.normalized_delta(s, u)
            loss = (pred_n - model.target_delta(s, target)).pow(2).mean()
            pred = s[:, -1] + pred_n * model.delta_std + model.delta_mean
            total += float(loss) * len(s)
            sq += float((pred[..., :3] - target[..., :3]).pow(2).sum(-1).mean()) * len(s)
            count += len(s)
    model.train()
    return math.sqrt(total / count), 100 * math.sqrt(sq / count)


def train(data: str | Path, spec: ModelSpec, config: TrainConfig, out: str | Path, progress: bool = True,
          val_data: str | Path | None = None) -> TrainResult:
    """Train ``spec`` on the dataset ``data`` and write the checkpoint ``out`` (resuming if possible).

    Args:
        data: Dataset file.
        spec: Model, state type and history (``nodes`` is taken from the data).
        config: Training settings.
        out: Checkpoint path; ``<out>.metrics.jsonl`` gets one row per epoch.
        progress: Show a progress bar.
        val_data: Validation file (default: the held-out 30 % of ``data``).

    Raises:
        DataError: If another process is writing ``out`` (see :mod:`dloshape.locks`).
    """
    out = resolved_output(out)  # through a symbolic link, not over it
    with output_lock(out), torch_threads(config.threads):
        return _train(data, spec, config, out, progress, val_data)


def _train(data: str | Path, spec: ModelSpec, config: TrainConfig, out: Path, progress: bool,
           val_data: str | Path | None) -> TrainResult:
    from tqdm import tqdm

    metrics_path = out.with_name(out.name + ".metrics.jsonl")
    if metrics_path.is_dir():
        raise DataError(f"{metrics_path}: a folder where the training's metrics file goes; move it away")
    device = config.resolved_device()
    if config.precision == "bf16" and device.type == "cpu":
        from dloshape.models.fast import bf16_supported

        if not bf16_supported():  # oneDNN has no bfloat16 LSTM here: it fails at the first batch otherwise
            raise ConfigError("precision bf16 needs a CPU with native bfloat16 (AVX512-BF16 or AMX), which this one "
                              "lacks: use precision fp32")
    train_set = WindowDataset(data, spec.history, spec.state, config.rollout_loss, "train", config.val_fraction,
                              config.split_seed)
    val_set = WindowDataset(val_data or data, spec.history, spec.state, 1, "val" if val_data is None else "all",
                            config.val_fraction, config.split_seed)
    spec = dataclasses.replace(spec, nodes=train_set.nodes)
    torch.manual_seed(config.seed)
    if config.init is not None:
        model = _initial_model(config, spec, train_set.fps)
        spec = model.spec
        if config.renormalize:
            model.set_normalization(Normalization.fit(train_set.states.numpy(), train_set.commands.numpy()))
    else:
        model = build_model(spec)
        model.set_normalization(Normalization.fit(train_set.states.numpy(), train_set.commands.numpy()))
    model.to(device)
    trainable = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.Adam(trainable, lr=config.lr)
    digest = f"{train_set.digest()}:{val_set.digest()}"
    meta = {"fps": train_set.fps, "cable": train_set.info.cable, "train_config": dataclasses.asdict(config),
            "data": {"path": str(data), "episodes": train_set.info.episodes, "seed": train_set.info.seed,
                     "digest": digest}}
    start_epoch = 0
    if out.exists():
        payload = load_checkpoint(out)
        # Same model, data and schedule; only the number of epochs (and where/how often it saves) may grow.
        loose = ("epochs", "checkpoint_every", "device", "threads")
        # A setting the checkpoint predates was run at its default (rollout_loss, patience, ...).
        saved = {**dataclasses.asdict(TrainConfig()), **dict(payload.get("train_config", {}))}
        saved_cfg = {k: v for k, v in saved.items() if k not in loose}
        this_cfg = {k: v for k, v in dataclasses.asdict(config).items() if k not in loose}
        if payload["spec"] != spec.to_dict() or saved_cfg != this_cfg:
            raise DataError(f"{out}: exists from another training run (model or settings differ); "
                            "choose another --out")
        _check_same_data(out, data, payload, meta)
        start_epoch = int(payload["epoch"])
        if start_epoch > config.epochs:
            raise ConfigError(f"{out}: already trained for {start_epoch} epochs, more than --epochs {config.epochs}; "
                              f"give --epochs {start_epoch} or more to go on, or choose another --out")
        model.load_state_dict(payload["weights"])
        if "optimizer" in payload:
            optimizer.load_state_dict(payload["optimizer"])
        if payload.get("stopped_early"):  # the stopping rule ended this run: nothing more to train
            return TrainResult(out, 0, start_epoch, 0.0, _last_metrics(out.with_name(out.name + ".metrics.jsonl")),
                               stopped_early=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    if start_epoch == 0 and metrics_path.exists():
        metrics_path.unlink()
    elif metrics_path.exists():
        _keep_rows_up_to(metrics_path, start_epoch)  # epochs after the last checkpoint are run again
    model.train()
    started = time.perf_counter()
    last: dict[str, float] = {}
    stopper = _Stopper(config.patience, config.min_delta, _rows(metrics_path))
    bar = tqdm(range(start_epoch, config.epochs), initial=start_epoch, total=config.epochs, unit="epoch",
               desc=f"train {spec.model} {spec.state} m={spec.history}", disable=not progress)
    finished: tuple[int, dict[str, Any], dict[str, Any]] | None = None  # the last finished epoch, not yet saved
    try:
        for epoch in bar:
            t0 = time.perf_counter()
            loader = train_set.batches(config.batch_size, shuffle=True, seed=config.seed * 100003 + epoch)
            running, count = 0.0, 0
            for batch in loader:
                s, u, y = (batch[k].to(device) for k in ("states", "commands", "targets"))
                with torch.autocast(device.type, dtype=torch.bfloat16, enabled=config.precision == "bf16"):
                    if config.rollout_loss == 1:
                        loss = one_step_loss(model, s, u, y)  # RMSE loss, fp32
                    else:
                        loss = rollout_loss(model, s, u, y, config.rollout_loss)
                if not torch.isfinite(loss):
                    raise DataError(f"training diverged at epoch {epoch + 1} (loss is {float(loss)}); lower --lr")
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                running += loss.item() * len(s)
                count += len(s)
            train_seconds = time.perf_counter() - t0
            val_loss, val_cm = _evaluate_one_step(model, val_set, device)
            last = {"epoch": epoch + 1, "train_loss": running / count, "val_loss": val_loss, "val_rmse_cm_h1": val_cm,
                    "seconds": time.perf_counter() - t0, "train_seconds": train_seconds}
            with metrics_path.open("a") as f:
                f.write(json.dumps(last) + "\n")
            bar.set_postfix(train=f"{last['train_loss']:.4f}", val_cm=f"{val_cm:.3f}")
            stop = stopper.update(val_cm)
            if stop or (epoch + 1) % config.checkpoint_every == 0 or epoch + 1 == config.epochs:
                with interrupts_deferred():  # a Ctrl-C now interrupts after the save, not inside it
                    save_checkpoint(out, model, optimizer=optimizer.state_dict(), epoch=epoch + 1,
                                    epochs=config.epochs, stopped_early=stop, **meta)
                    finished = None
                if stop:
                    return TrainResult(out, epoch + 1 - start_epoch, start_epoch, time.perf_counter() - started,
                                       last, stopped_early=True)
            else:  # kept in memory, so that an interruption loses no finished epoch
                finished = (epoch + 1, copy.deepcopy(model.state_dict()), copy.deepcopy(optimizer.state_dict()))
    except KeyboardInterrupt:
        if finished is not None:  # the weights of the epoch under way are half-updated: save the last whole one
            model.load_state_dict(finished[1])
            with interrupts_deferred():  # a second Ctrl-C must not cancel the save of the first one's epoch
                save_checkpoint(out, model, optimizer=finished[2], epoch=finished[0], epochs=config.epochs, **meta)
        raise
    finally:
        bar.close()
    if start_epoch >= config.epochs:
        last = _last_metrics(metrics_path)
    return TrainResult(out, config.epochs - start_epoch, start_epoch, time.perf_counter() - started, last)


def _check_same_data(out: Path, data: str | Path, payload: dict[str, Any], meta: dict[str, Any]) -> None:
    """Refuse to resume ``out`` on a dataset other than the one it was trained on so far.

    The data is identified by its content digest; a checkpoint from before digests were recorded
    is compared by its cable, rate, episode count and seed.

    Raises:
        DataError: Naming what differs.
    """
    saved, now = dict(payload.get("data") or {}), meta["data"]
    differs = []
    if "digest" in saved and saved["digest"] != now["digest"]:
        differs.append("content differs")
    saved_cable = (payload.get("cable") or {}).get("name")
    if saved_cable != meta["cable"].get("name"):
        differs.append(f"cable {meta['cable'].get('name')}, was {saved_cable}")
    if payload.get("fps") is not None and float(payload["fps"]) != float(meta["fps"]):
        differs.append(f"{meta['fps']:g} fps, was {float(payload['fps']):g}")
    for key in ("episodes", "seed"):
        if key in saved and saved[key] != now[key]:
            differs.append(f"{key} {now[key]}, was {saved[key]}")
    if saved.get("path") != now["path"]:
        differs.append(f"path {now['path']}, was {saved.get('path')}")
    if differs:
        raise DataError(f"{out}: was trained on another dataset than {data} ({'; '.join(differs)}); resume it on "
                        "its own data, or choose another --out")


def _initial_model(config: TrainConfig, spec: ModelSpec, data_fps: float) -> DynamicsModel:
    """The ``--init`` checkpoint's model, checked against ``spec`` and the data, with ``--freeze`` applied."""
    assert config.init is not None
    payload = load_checkpoint(config.init)
    try:
        start = ModelSpec(**payload["spec"])
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(f"{config.init}: the checkpoint's model spec is missing or invalid ({exc})") from None
    check_pairing(f"--init {config.init}", start, CheckpointInfo.from_payload(config.init, payload).fps,
                  nodes=spec.nodes, state=spec.state, data_fps=data_fps)
    for field in ("model", "history"):
        if getattr(start, field) != getattr(spec, field):
            raise DataError(f"--init {config.init}: its {field} is {getattr(start, field)!r}, this training's is "
                            f"{getattr(spec, field)!r}; fine-tuning keeps the architecture and the data's node count")
    for field in ("hidden", "layers"):
        if getattr(spec, field) is not None and getattr(spec, field) != getattr(start, field):
            raise DataError(f"--init {config.init}: its {field} is {getattr(start, field)}, not "
                            f"{getattr(spec, field)}; leave --{field} out to take the checkpoint's")
    model = build_model(start)
    try:
        model.load_state_dict(checked_weights(f"--init {config.init}", payload))
    except RuntimeError as exc:
        raise DataError(f"--init {config.init}: weights do not fit the {start.model} model ({exc})") from None
    if config.freeze == "lstm":
        lstm = getattr(model, "lstm", None)
        if not isinstance(lstm, torch.nn.LSTM):
            raise ConfigError(f"--freeze lstm: the {start.model} model has no LSTM layers to freeze")
        for p in lstm.parameters():
            p.requires_grad_(False)
    return model


class _Stopper:
    """The early-stopping rule: ``update(val)`` is True once ``patience`` epochs in a row have not
    brought ``val`` below ``(1 - min_delta)`` times its best so far; ``rows``: the epochs already run."""

    def __init__(self, patience: int | None, min_delta: float, rows: list[dict[str, Any]]):
        self.patience, self.min_delta = patience, min_delta
        self.best, self.waited = math.inf, 0
        for row in rows:
            self.update(float(row["val_rmse_cm_h1"]))

    def update(self, val: float) -> bool:
        if val < (1 - self.min_delta) * self.best:
            self.best, self.waited = val, 0
        else:
            self.waited += 1
        return self.patience is not None and self.waited >= self.patience


def _rows(path: Path) -> list[dict[str, Any]]:
    """The metrics rows of ``path`` (none when it is missing)."""
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _keep_rows_up_to(path: Path, epoch: int) -> None:
    """Drop the metrics rows of epochs after ``epoch`` (and a torn last line), rewriting ``path`` atomically."""
    kept = []
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line torn by an interruption
        if isinstance(row, dict) and int(row.get("epoch", 0)) <= epoch:
            kept.append(line)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("".join(line + "\n" for line in kept))
    os.replace(tmp, path)


def _last_metrics(path: Path) -> dict[str, Any]:
    if not path.exists():
        return {}
    lines = path.read_text().strip().splitlines()
    return json.loads(lines[-1]) if lines else {}

