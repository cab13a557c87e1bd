"""The baselines: persistence, constant velocity and the ridge model, scored as the learned models are."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from dloshape.cli import main
from dloshape.data.store import load_episodes, write_dataset
from dloshape.data.windows import WindowDataset, split_episodes
from dloshape.errors import ConfigError
from dloshape.evaluate import evaluate_baselines
from dloshape.models.base import Normalization
from dloshape.models.baselines import baseline_spec, fit_baseline
from dloshape.sim import CABLES


def _write_linear_system(path: Path, episodes: int = 10, frames: int = 40, nodes: int = 4, seed: int = 0) -> None:
    """Episodes of an exactly linear system: X_k = X_{k-1} + 0.6 (X_{k-1} - X_{k-2}) - 0.05 X_{k-1} + B U_{k-1}."""
    rng = np.random.default_rng(seed)
    b = 0.01 * rng.normal(size=(nodes * 3, 12))
    out = []
    for i in range(episodes):
        u = rng.normal(size=(frames, 12))
        x = np.zeros((frames, nodes * 3))
        x[0] = x[1] = 0.1 * rng.normal(size=nodes * 3)
        for k in range(2, frames):
            x[k] = x[k - 1] + 0.6 * (x[k - 1] - x[k - 2]) - 0.05 * x[k - 1] + b @ u[k - 1]
        pos = x.reshape(frames, nodes, 3)
        out.append({"positions": pos, "velocities": np.zeros_like(pos), "commands": u,
                    "joint_positions": np.zeros((frames, 12)), "joint_velocities": np.zeros((frames, 12)),
                    "time": np.arange(frames) / 20.0, "index": i, "seed_entropy": 1, "attempt": 0})
    attrs = {"cable": CABLES["original"].to_dict(), "fps": 20.0, "seed": seed, "generator": {},
             "package_version": "test", "created": "test", "nodes": nodes, "frames_per_episode": frames,
             "dropped": {}, "episodes_requested": episodes}
    write_dataset(path, attrs, iter(out), episodes)


def test_persistence_rmse_is_the_mean_motion_over_h(tiny_data: Path) -> None:
    got = evaluate_baselines(tiny_data, [1, 3, 7], which=[("persistence", None)], timing=False)["persistence"]
    episodes = load_episodes(tiny_data, ("positions",))
    _, val = split_episodes(len(episodes), 0.3, 0)
    for h in (1, 3, 7):
        sq = []
        for e in val:
            p = episodes[e]["positions"]  # (T, N, 3)
            for k in range(1, len(p) - 7 + 1):  # the windows of history 1 and horizon 7
                sq.append(np.mean(np.sum((p[k + h - 1] - p[k - 1]) ** 2, axis=-1)))
        assert got.rmse_cm[h] == pytest.approx(100 * np.sqrt(np.mean(sq)), rel=1e-5)
    assert got.params == 0 and got.flops_per_sample == 0


def test_constant_velocity_extrapolates_the_last_change() -> None:
    model = fit_baseline(baseline_spec("constant-velocity", nodes=3))
    states = torch.randn(2, 2, 3, 3)
    torch.testing.assert_close(model(states, torch.zeros(2, 2, 12)), 2 * states[:, 1] - states[:, 0])
    with pytest.raises(ConfigError, match="at least 2"):
        fit_baseline(baseline_spec("constant-velocity", history=1))


def test_ridge_recovers_an_exactly_linear_system(tmp_path: Path) -> None:
    path = tmp_path / "linear.h5"
    _write_linear_system(path)
    result = evaluate_baselines(path, [1, 10], which=[("ridge", 2), ("persistence", None)], timing=False)
    ridge, still = result["ridge_m2"].rmse_cm, result["persistence"].rmse_cm
    assert ridge[10] < 1e-3 * still[10] and ridge[1] < 1e-3 * still[1]
    # With too short a history it cannot be exact: the system has two steps of memory.
    short = evaluate_baselines(path, [10], which=[("ridge", 1)], timing=False)["ridge_m1"].rmse_cm
    assert short[10] > 100 * ridge[10]


def test_ridge_weights_are_the_systems_own(tmp_path: Path) -> None:
    path = tmp_path / "linear.h5"
    _write_linear_system(path)
    train = WindowDataset(path, 2, "pos", 1, "train")
    norm = Normalization.fit(train.states.numpy(), train.commands.numpy())
    # alpha = 0: plain least squares, which must find the system's own coefficients.
    model = fit_baseline(baseline_spec("ridge", history=2, nodes=4), train.batches(64, shuffle=False), norm,
                         alpha=0.0)
    # X_k on a probe: the system's own rule, applied by hand.
    states, commands = torch.randn(5, 2, 4, 3, dtype=torch.float32) * 0.1, torch.randn(5, 2, 12)
    with torch.no_grad():
        want = model(states, commands)
    rng = np.random.default_rng(0)
    b = 0.01 * rng.normal(size=(12, 12))
    x1, x0 = states[:, 1].reshape(5, -1).double().numpy(), states[:, 0].reshape(5, -1).double().numpy()
    truth = x1 + 0.6 * (x1 - x0) - 0.05 * x1 + commands[:, 1].double().numpy() @ b.T
    np.testing.assert_allclose(want.reshape(5, -1).double().numpy(), truth, atol=2e-5)


def test_ridge_needs_its_training_windows() -> None:
    with pytest.raises(ConfigError, match="fitted"):
        fit_baseline(baseline_spec("ridge", history=3))
    with pytest.raises(ConfigError, match="unknown baseline"):
        baseline_spec("oracle")


def test_cli_evaluate_baselines(tiny_data: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", "--data", str(tiny_data), "--baselines", "--horizons", "1", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["checkpoint"] is None
    assert list(out["baselines"]) == ["persistence", "constant-velocity", "ridge_m1", "ridge_m3", "ridge_m5",
                                      "ridge_m7"]
    assert all(set(r["rmse_cm"]) == {"1", "2"} and r["rmse_cm"]["1"] > 0 for r in out["baselines"].values())
    assert main(["evaluate", "--data", str(tiny_data), "--baselines", "--horizons", "1"]) == 0
    text = capsys.readouterr().out
    assert "persistence" in text and "ridge_m7" in text
