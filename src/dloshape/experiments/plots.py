"""Figures: Fig. 5-style cable shapes (initial to final in grey, target in blue) and error over time."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dloshape.errors import ConfigError

__all__ = ["check_plot_path", "plot_trial"]


def check_plot_path(path: str | Path) -> Path:
    """``path`` as a Path if matplotlib writes its kind of file (PNG, PDF, SVG, ...; no suffix: PNG),
    so that a trial is not run for a picture that cannot be saved."""
    from matplotlib.backend_bases import FigureCanvasBase

    path = Path(path)
    suffix = path.suffix.lower().lstrip(".")
    formats = FigureCanvasBase.get_supported_filetypes()
    if suffix and suffix not in formats:
        raise ConfigError(f"plot path must end in one of {', '.join('.' + f for f in sorted(formats))}, "
                          f"got {path.name!r}")
    return path


def plot_trial(shapes: Sequence[np.ndarray], target: np.ndarray, errors: Sequence[float], period: float,
               path: str | Path, title: str = "", tolerance: float | None = None) -> Path:
    """Write a PNG: left, 3D cable shapes over the trial (grey, darker = later) and the target
    (blue); right, RMSE to the target against time."""
    from matplotlib.figure import Figure  # no pyplot: no global backend, no figure registry

    path = check_plot_path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = Figure(figsize=(11, 4.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    picks = np.unique(np.linspace(0, len(shapes) - 1, min(len(shapes), 15)).astype(int))
    for rank, k in enumerate(picks):
        shade = 0.8 - 0.6 * rank / max(len(picks) - 1, 1)
        s = shapes[k]
        ax.plot(s[:, 0], s[:, 1], s[:, 2], color=str(shade), lw=1.0 if k != picks[-1] else 2.0)
    ax.plot(target[:, 0], target[:, 1], target[:, 2], color="tab:blue", lw=2.5, label="target")
    ax.scatter(*shapes[0][[0, -1]].T, color="0.5", s=10)
    pts = np.concatenate([np.concatenate([shapes[k] for k in picks]), target])
    ax.set_box_aspect(np.maximum(np.ptp(pts, axis=0), 0.05))  # true proportions
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title("cable shape, initial (light) to final (dark)")
    ax2 = fig.add_subplot(1, 2, 2)
    t = np.arange(len(errors)) * period
    ax2.plot(t, 100 * np.asarray(errors), color="k")
    if tolerance is not None:
        ax2.axhline(100 * tolerance, color="tab:red", ls="--", lw=1, label=f"e = {100 * tolerance:g} cm")
        ax2.legend()
    ax2.set_xlabel("time [s]")
    ax2.set_ylabel("RMSE to target [cm]")
    ax2.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path
