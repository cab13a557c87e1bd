"""Training windows: (history of m states and commands) -> the next h states, as a PyTorch dataset.

Glossary: M history (the paper's m), H horizon, N nodes, D per-node state size (3 for Type 2
"pos", 6 for Type 1 "pos-vel"), A = 12 command entries.

A window of episode e starting at frame k (k >= M) holds

* ``states``   (M, N, D): X_{k-M} ... X_{k-1}
* ``commands`` (M + H - 1, A): U_{k-M} ... U_{k+H-2}  (the first M go with the history; the rest
  drive a recursive rollout over the horizon)
* ``targets``  (H, N, D): X_k ... X_{k+H-1}

so no window ever crosses an episode boundary. Episodes are split into training and validation
sets 7:3 with a fixed seed, never windows.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from dloshape.data.store import load_episodes, read_info
from dloshape.errors import ConfigError

__all__ = ["STATE_DIMS", "WindowDataset", "episode_states", "split_episodes"]

STATE_DIMS = {"pos": 3, "pos-vel": 6}


def state_dim(state: str) -> int:
    if state not in STATE_DIMS:
        raise ConfigError(f"state must be 'pos' (Type 2) or 'pos-vel' (Type 1), got {state!r}")
    return STATE_DIMS[state]


def split_episodes(n_episodes: int, val_fraction: float = 0.3, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Episode indices of the training and validation sets (a seeded permutation, 7:3 by default)."""
    if not 0 < val_fraction < 1:
        raise ConfigError(f"val_fraction must be in (0, 1), got {val_fraction}")
    if n_episodes < 2:
        raise ConfigError(f"need at least 2 episodes to split, got {n_episodes}")
    order = np.random.default_rng(seed).permutation(n_episodes)
    n_val = min(max(1, round(val_fraction * n_episodes)), n_episodes - 1)
    return np.sort(order[n_val:]), np.sort(order[:n_val])


def episode_states(episode: dict[str, np.ndarray], state: str) -> np.ndarray:
    """(T, N, D) states of one episode for the given state type."""
    if state_dim(state) == 3:
        return episode["positions"]
    return np.concatenate([episode["positions"], episode["velocities"]], axis=-1)


class WindowDataset(Dataset):
    """Windows of one split of a dataset file, held in memory as float32 tensors.

    Args:
        path: A dataset file written by ``dloshape collect``.
        history: M, the number of past states and commands in the model input.
        state: ``"pos"`` (Type 2) or ``"pos-vel"`` (Type 1).
        horizon: H, the number of future states per window (1 for one-step training).
        split: ``"train"``, ``"val"`` or ``"all"``.
        val_fraction: Share of episodes in the validation set.
        split_seed: Seed of the episode split.
    """

    def __init__(self, path: str | Path, history: int, state: str = "pos", horizon: int = 1, split: str = "train",
                 val_fraction: float = 0.3, split_seed: int = 0):
        if history < 1 or horizon < 1:
            raise ConfigError(f"history and horizon must be >= 1, got {history} and {horizon}")
        if split not in ("train", "val", "all"):
            raise ConfigError(f"split must be 'train', 'val' or 'all', got {split!r}")
        self.dim = state_dim(state)
        info = read_info(path)
        self.info = info
        self.path = Path(path)
        self.history, self.horizon, self.state = history, horizon, state
        self.nodes = info.nodes
        frames = info.frames_per_episode
        if history + horizon > frames:
            raise ConfigError(f"history + horizon ({history + horizon}) exceeds the {frames} frames of an episode")
        train, val = split_episodes(info.episodes, val_fraction, split_seed)
        chosen = {"train": train, "val": val, "all": np.arange(info.episodes)}[split]
        fields = ("positions", "commands") if self.dim == 3 else ("positions", "velocities", "commands")
        episodes = load_episodes(path, fields)
        self.episodes = chosen
        states = np.stack([episode_states(episodes[e], state) for e in chosen])
        self.states = torch.from_numpy(states.astype(np.float32))  # (E, T, N, D)
        self.commands = torch.from_numpy(np.stack([episodes[e]["commands"] for e in chosen]).astype(np.float32))
        self.fps = info.fps
        starts = np.arange(history, frames - horizon + 1)
        self.index = np.array([(e, k) for e in range(len(chosen)) for k in starts], dtype=np.int64)

    def digest(self) -> str:
        """A digest of the windows' content (the chosen episodes' states and commands): two datasets
        with the same digest train a model alike, whatever their paths and dates."""
        import hashlib

        h = hashlib.blake2b(digest_size=16)
        h.update(np.asarray(self.episodes, dtype=np.int64).tobytes())
        h.update(self.states.numpy().tobytes())
        h.update(self.commands.numpy().tobytes())
        return h.hexdigest()

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        e, k = self.index[i]
        m, h = self.history, self.horizon
        return {"states": self.states[e, k - m:k], "commands": self.commands[e, k - m:k + h - 1],
                "targets": self.states[e, k:k + h]}

    def batches(self, batch_size: int, shuffle: bool, seed: int = 0) -> torch.utils.data.DataLoader:
        """A DataLoader over this dataset with its own seeded generator."""
        generator = torch.Generator().manual_seed(seed)
        return torch.utils.data.DataLoader(self, batch_size=batch_size, shuffle=shuffle, generator=generator)
