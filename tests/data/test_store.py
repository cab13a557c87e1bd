from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from dloshape import ConfigError, DataError
from dloshape.cli import main
from dloshape.data.store import read_info, write_dataset
from dloshape.data.windows import WindowDataset, split_episodes

T, N = 12, 4


def _synthetic(path: Path, episodes: int = 5) -> Path:
    """A dataset whose positions encode (episode, frame): x = 1000 * e + t."""
    def gen():  # type: ignore[no-untyped-def]
        for e in range(episodes):
            pos = np.zeros((T, N, 3))
            pos[..., 0] = 1000 * e + np.arange(T)[:, None]
            cmd = np.zeros((T, 12))
            cmd[:, 0] = 1000 * e + np.arange(T)
            yield {"positions": pos, "velocities": pos * 0 + 1, "joint_positions": np.zeros((T, 12)),
                   "joint_velocities": np.zeros((T, 12)), "commands": cmd, "time": np.arange(T) / 20,
                   "index": e, "attempt": 0, "seed_entropy": 0}
    attrs = {"cable": {"name": "synthetic"}, "fps": 20.0, "seed": 0, "generator": {}, "package_version": "test",
             "created": "now", "nodes": N, "frames_per_episode": T, "dropped": {}}
    write_dataset(path, attrs, gen(), episodes)
    return path


@pytest.mark.parametrize(("history", "horizon"), [(1, 1), (5, 1), (3, 4)])
def test_windows_never_cross_episodes(tmp_path: Path, history: int, horizon: int) -> None:
    path = _synthetic(tmp_path / "s.h5", episodes=5)
    ds = WindowDataset(path, history=history, horizon=horizon, split="all")
    assert len(ds) == 5 * (T - history - horizon + 1)
    for i in range(len(ds)):
        item = ds[i]
        frames = np.concatenate([item["states"][:, 0, 0].numpy(), item["targets"][:, 0, 0].numpy()])
        episode = frames // 1000
        assert (episode == episode[0]).all()  # one episode
        assert np.array_equal(np.diff(frames), np.ones(len(frames) - 1))  # consecutive frames
        cmd = item["commands"][:, 0].numpy()
        assert np.array_equal(cmd, frames[: history + horizon - 1])  # U_{k-m} .. U_{k+h-2}
    assert {int(ds[i]["states"][0, 0, 0]) // 1000 for i in range(len(ds))} == set(range(5))


def test_type1_state_has_velocities(tmp_path: Path) -> None:
    ds = WindowDataset(_synthetic(tmp_path / "s.h5"), history=2, state="pos-vel", split="all")
    assert ds[0]["states"].shape == (2, N, 6) and float(ds[0]["states"][0, 0, 3]) == 1.0
    assert ds.states.shape == (5, T, N, 6)


def test_split_is_seeded_disjoint_and_seven_to_three() -> None:
    train, val = split_episodes(1000, 0.3, seed=0)
    assert len(train) == 700 and len(val) == 300 and not set(train) & set(val)
    again, _ = split_episodes(1000, 0.3, seed=0)
    other, _ = split_episodes(1000, 0.3, seed=1)
    assert np.array_equal(train, again) and not np.array_equal(train, other)


def test_train_and_val_windows_come_from_their_episodes(tmp_path: Path) -> None:
    path = _synthetic(tmp_path / "s.h5", episodes=10)
    train, val = WindowDataset(path, 2, split="train"), WindowDataset(path, 2, split="val")
    seen = lambda ds: {int(ds[i]["states"][0, 0, 0]) // 1000 for i in range(len(ds))}  # noqa: E731
    assert seen(train) == set(train.episodes.tolist()) and seen(val) == set(val.episodes.tolist())
    assert len(train.episodes) == 7 and len(val.episodes) == 3


def test_window_errors(tmp_path: Path) -> None:
    path = _synthetic(tmp_path / "s.h5")
    with pytest.raises(ConfigError, match="exceeds"):
        WindowDataset(path, history=10, horizon=5)
    with pytest.raises(ConfigError, match="Type 2"):
        WindowDataset(path, history=1, state="velocity")


def test_truncated_file_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = _synthetic(tmp_path / "good.h5")
    bad = tmp_path / "bad.h5"
    bad.write_bytes(good.read_bytes()[:3000])
    with pytest.raises(DataError, match=r"bad\.h5.*truncated or corrupt"):
        read_info(bad)
    assert main(["info", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("dloshape: error:") and "bad.h5" in err and "\n" not in err


def test_foreign_and_broken_files(tmp_path: Path) -> None:
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["data"] = np.arange(3)
    with pytest.raises(DataError, match="not a dloshape dataset"):
        read_info(foreign)
    text = tmp_path / "text.h5"
    text.write_text("hello")
    with pytest.raises(DataError, match=r"text\.h5"):
        read_info(text)
    broken = _synthetic(tmp_path / "broken.h5")
    with h5py.File(broken, "a") as f:
        del f["episodes"]["000002"]["commands"]
    with pytest.raises(DataError, match="lacks 'commands'"):
        read_info(broken)
    with pytest.raises(DataError, match="no such file"):
        read_info(tmp_path / "missing.h5")


def test_info_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _synthetic(tmp_path / "s.h5")
    assert main(["info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert {"format_version", "episodes", "frames", "fps", "nodes", "cable", "seed"} <= set(info)
    assert info["episodes"] == 5 and info["frames"] == 5 * T
