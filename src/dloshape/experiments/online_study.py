"""How much online learning (OL) can change the model within a trial: a test-then-train replay.

A cable (usually one the model was not trained on) is moved by the data collector's random
waypoint motion; along the way, at every step, the model first predicts the next state (that
prediction's error is what a controller would have suffered), then OL takes its one Adam step on
the residual. Replaying the same motion with several learning rates — and without OL — shows
whether, and from which learning rate on, the update changes the predictions enough to matter
within the length of a trial. This does not involve the controller, so differences come from OL
alone.

``dloshape reproduce online --cable shorter`` writes ``online.md`` and ``online.png``.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dloshape.errors import ConfigError

__all__ = ["OnlineAblation", "online_ablation", "write_online_ablation"]


@dataclass
class OnlineAblation:
    cable: str
    steps: int
    episodes: int
    fps: float  # the model's rate, the replay's
    lrs: list[float]  # 0 = no online learning
    rmse_cm: dict[float, np.ndarray]  # lr -> (episodes, steps) one-step error before each update
    head_change: dict[float, float]  # lr -> relative change of the head's weights at the end, mean over episodes


def _motion(cable: Any, steps: int, seed: int, index: int, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """(steps, n, 3) positions and (steps, 12) commands of the collector's episode ``index`` (seed
    ``seed``, starts spread as the trials' are), made as `dloshape collect` makes it."""
    from dloshape.data.collect import CollectConfig, run_episode

    config = CollectConfig(cable=cable, episodes=index + 1, duration=steps / fps, fps=fps, seed=seed, perturb=0.5)
    episode = run_episode(config, index)
    if episode.arrays is None:
        raise ConfigError(f"could not move the {cable.name!r} cable for {steps} steps: {episode.dropped}")
    return episode.arrays["positions"], episode.arrays["commands"]


def online_ablation(checkpoint: str | Path, cable: str, lrs: tuple[float, ...] = (0.0, 5e-7, 1e-5, 1e-4, 1e-3),
                    steps: int = 200, episodes: int = 3, seed: int = 1, interpolation: str = "index",
                    quiet: bool = True) -> OnlineAblation:
    """Replay ``episodes`` random motions of ``steps`` steps with OL at each learning rate. The
    default seed 1 keeps the motions apart from a dataset collected with seed 0 (the bundled
    model's training data)."""
    import torch
    from tqdm import tqdm

    from dloshape.control.interpolate import resample_nodes
    from dloshape.control.online import OnlineConfig, OnlineLearner
    from dloshape.models import load_model
    from dloshape.models.checkpoint import model_fps
    from dloshape.sim import CABLES

    if cable not in CABLES:
        raise ConfigError(f"unknown cable {cable!r}; see `dloshape cables`")
    spec_cable = CABLES[cable]
    base = load_model(checkpoint)
    if base.spec.state != "pos":
        raise ConfigError("the online ablation replays positions only: use a Type 2 (pos) model")
    m = base.spec.history
    fps = model_fps(base)
    rmse: dict[float, np.ndarray] = {lr: np.zeros((episodes, steps - m)) for lr in lrs}
    change: dict[float, list[float]] = {lr: [] for lr in lrs}
    bar = tqdm(total=episodes * len(lrs), desc="online", unit="replay", disable=quiet)
    for e in range(episodes):
        positions, commands = _motion(spec_cable, steps, seed, e, fps)
        model_x = np.stack([resample_nodes(p, base.spec.nodes, interpolation) if len(p) != base.spec.nodes else p
                            for p in positions])
        for lr in lrs:
            model = copy.deepcopy(base)
            head0 = torch.cat([p.detach().flatten() for p in model.head.parameters()])
            learner = OnlineLearner(model, OnlineConfig(lr=lr)) if lr > 0 else None
            for k in range(m, steps):  # predict X_k from the m states and commands before it
                s, u = model_x[k - m:k], commands[k - m:k]
                with torch.no_grad():
                    pred = model(torch.as_tensor(s[None], dtype=torch.float32),
                                 torch.as_tensor(u[None], dtype=torch.float32))[0].numpy()
                err = np.sqrt(((pred - model_x[k]) ** 2).sum(-1).mean())
                rmse[lr][e, k - m] = 100 * err
                if learner is not None:
                    learner.update(s, u, model_x[k])
            head1 = torch.cat([p.detach().flatten() for p in model.head.parameters()])
            change[lr].append(float((head1 - head0).norm() / head0.norm()))
            bar.update(1)
    bar.close()
    return OnlineAblation(cable, steps, episodes, fps, list(lrs), rmse,
                          {lr: float(np.mean(v)) for lr, v in change.items()})


def write_online_ablation(result: OnlineAblation, out: str | Path) -> Path:
    """``online.md`` (a table) and ``online.png`` (error against time per learning rate)."""
    from matplotlib.figure import Figure  # no pyplot: no global backend, no figure registry

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    base = result.rmse_cm[result.lrs[0]]
    third = max(1, base.shape[1] // 3)
    lines = ["| OL learning rate | one-step RMSE [cm], whole replay | last third | vs. no OL (last third) | "
             "head change |", "|---|---|---|---|---|"]
    ref = float(base[:, -third:].mean()) if result.lrs[0] == 0 else float("nan")
    for lr in result.lrs:
        r = result.rmse_cm[lr]
        last = float(r[:, -third:].mean())
        rel = f"{100 * (last / ref - 1):+.1f} %" if np.isfinite(ref) and lr > 0 else "—"
        name = "none" if lr == 0 else f"{lr:g}"
        lines.append(f"| {name} | {r.mean():.3f} | {last:.3f} | {rel} | {result.head_change[lr]:.2e} |")
    md = out / "online.md"
    md.write_text(f"# Online learning within a trial: {result.cable} cable, {result.episodes} replays of "
                  f"{result.steps} steps ({result.steps / result.fps:g} s)\n\nTest-then-train: each step's prediction "
                  "error is measured before that step's update. Head change: ||W - W_offline|| / ||W_offline|| "
                  "at the end of a replay.\n\n" + "\n".join(lines) + "\n")
    fig = Figure(figsize=(7, 4))
    ax = fig.subplots()
    t = np.arange(base.shape[1]) / result.fps
    for lr in result.lrs:
        ax.plot(t, result.rmse_cm[lr].mean(0), label="no OL" if lr == 0 else f"lr {lr:g}", lw=1.2)
    ax.set_xlabel("time in the replay [s]")
    ax.set_ylabel("one-step RMSE [cm]")
    ax.set_title(f"online learning on the {result.cable} cable")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "online.png", dpi=120)
    return md
