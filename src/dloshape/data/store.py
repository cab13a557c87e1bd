"""The dataset file format (HDF5): writing, reading, validation and summaries.

Layout (format version 1)::

    /                        attrs: kind="dloshape-dataset", format_version, cable (JSON), fps, seed,
                                    generator (JSON), package_version, created, nodes, frames_per_episode,
                                    episodes, dropped (JSON: reason -> count)
    /episodes/<000123>/      attrs: index, seed_entropy, attempt
        positions         (T, N, 3) float32  node positions, world frame, m
        velocities        (T, N, 3) float32  node velocities, m/s
        joint_positions   (T, 12)   float32  measured joint angles, rad
        joint_velocities  (T, 12)   float32  measured joint velocities, rad/s
        commands          (T, 12)   float32  commanded joint velocities U_t, applied during [t, t+1)
        time              (T,)      float64  s since the episode's first frame

The file holds no normalisation statistics: a model's come from its own training split (they are in
its checkpoint). Older files may carry a ``/stats`` group over all episodes, validation included;
it is ignored.

Frame t holds the state X_t observed at time t / fps and the command U_t sent right after it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dloshape.errors import DataError, first_line

if TYPE_CHECKING:
    from dloshape.sim.cable import CableSpec

__all__ = [
    "EPISODE_FIELDS",
    "FORMAT_VERSION",
    "KIND",
    "DatasetInfo",
    "open_dataset",
    "read_info",
    "write_dataset",
]

FORMAT_VERSION = 1
KIND = "dloshape-dataset"
EPISODE_FIELDS = ("positions", "velocities", "joint_positions", "joint_velocities", "commands", "time")


def write_dataset(path: Path, attrs: dict[str, Any], episodes: Any, n_episodes: int) -> None:
    """Write a complete dataset file from an iterable of episode dicts (streamed, one at a time).

    The file is written under a temporary name and renamed into place only when complete.
    """
    import h5py

    path = Path(path)
    tmp = path.with_name(path.name + ".partial")
    written = 0
    with h5py.File(tmp, "w") as f:
        for key, value in attrs.items():
            f.attrs[key] = json.dumps(value) if isinstance(value, (dict, list)) else value
        f.attrs["kind"] = KIND
        f.attrs["format_version"] = FORMAT_VERSION
        group = f.create_group("episodes")
        for episode in episodes:
            g = group.create_group(f"{written:06d}")
            for name in EPISODE_FIELDS:
                dtype = np.float64 if name == "time" else np.float32
                g.create_dataset(name, data=np.asarray(episode[name], dtype=dtype), compression="gzip",
                                 compression_opts=1, shuffle=True)
            for key in ("index", "seed_entropy", "attempt"):
                g.attrs[key] = int(episode[key])
            written += 1
        if written != n_episodes:
            raise DataError(f"{path}: expected {n_episodes} episodes, got {written}")
        f.attrs["episodes"] = written
    tmp.replace(path)


@dataclass(frozen=True)
class DatasetInfo:
    """Summary of a dataset file (what ``dloshape info`` prints)."""

    path: str
    format_version: int
    episodes: int
    frames: int
    frames_per_episode: int
    fps: float
    nodes: int
    cable: dict[str, Any]
    seed: int
    duration_s: float
    dropped: dict[str, int]
    package_version: str
    created: str
    generator: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        from dataclasses import asdict

        return asdict(self)

    def cable_fields(self) -> dict[str, Any]:
        """The ``cable`` attribute, checked to hold a name and a length, diameter and mass in numbers.

        Raises:
            DataError: The attribute lacks one of them.
        """
        cable = self.cable
        if not (isinstance(cable.get("name"), str)
                and all(isinstance(cable.get(k), (int, float)) for k in ("length", "diameter", "mass"))):
            raise DataError(f"{self.path}: corrupt dataset attribute 'cable' (it needs a name, and a length, "
                            "diameter and mass in numbers)")
        return cable

    def cable_spec(self) -> CableSpec:
        """The dataset's cable, rebuilt from its ``cable`` attribute.

        Raises:
            DataError: The attribute does not make a valid :class:`~dloshape.sim.cable.CableSpec`.
        """
        from dloshape.sim.cable import CableSpec

        try:
            return CableSpec.from_dict(self.cable)
        except (TypeError, ValueError, KeyError) as exc:
            raise DataError(f"{self.path}: corrupt dataset attribute 'cable' ({exc})") from None


def _fail(path: Path, problem: str) -> DataError:
    return DataError(f"{path}: {problem}")


def open_dataset(path: str | Path) -> Any:
    """Open a dataset file read-only after checking it is a complete dloshape dataset.

    Returns:
        An open ``h5py.File`` (use it as a context manager).

    Raises:
        DataError: Missing, truncated, corrupt, foreign or unsupported file, naming the file and problem.
    """
    import h5py

    path = Path(path)
    if not path.exists():
        raise _fail(path, "no such file")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise _fail(path, f"not a readable HDF5 file (truncated or corrupt): {first_line(exc)}") from None
    try:
        kind = f.attrs.get("kind")
        if kind != KIND:
            raise _fail(path, "not a dloshape dataset (its 'kind' attribute is missing or different)")
        version = int(f.attrs.get("format_version", -1))
        if version != FORMAT_VERSION:
            raise _fail(path, f"unsupported format version {version} (this dloshape reads {FORMAT_VERSION})")
        if "episodes" not in f:
            raise _fail(path, "incomplete dataset (no 'episodes' group)")
        n_nodes = int(f.attrs["nodes"])
        frames = int(f.attrs["frames_per_episode"])
        names = sorted(f["episodes"].keys())
        if len(names) != int(f.attrs["episodes"]):
            raise _fail(path, f"has {len(names)} episodes but says {int(f.attrs['episodes'])}")
        for name in names:
            g = f["episodes"][name]
            for field_name in EPISODE_FIELDS:
                if field_name not in g:
                    raise _fail(path, f"episode {name} lacks '{field_name}'")
            if g["positions"].shape != (frames, n_nodes, 3) or g["commands"].shape != (frames, 12):
                raise _fail(path, f"episode {name} has positions {g['positions'].shape} and commands "
                                  f"{g['commands'].shape}, expected ({frames}, {n_nodes}, 3) and ({frames}, 12)")
    except DataError:
        f.close()
        raise
    except (KeyError, ValueError, OSError) as exc:
        f.close()
        raise _fail(path, f"corrupt dataset ({exc})") from None
    return f


def _json_attr(path: Path, attrs: Any, name: str) -> dict[str, Any]:
    """The JSON object stored in the attribute ``name``, or a DataError naming the file and the attribute."""
    try:
        value = json.loads(attrs[name])
    except KeyError:
        raise _fail(path, f"corrupt dataset (no '{name}' attribute)") from None
    except (TypeError, ValueError) as exc:
        raise _fail(path, f"corrupt dataset attribute '{name}' (not JSON: {first_line(exc)})") from None
    if not isinstance(value, dict):
        raise _fail(path, f"corrupt dataset attribute '{name}' (a JSON {type(value).__name__}, not an object)")
    return value


def read_info(path: str | Path) -> DatasetInfo:
    """Validate ``path`` and summarise it.

    Raises:
        DataError: A file :func:`open_dataset` refuses, corrupt attributes, or no episodes.
    """
    path = Path(path)
    with open_dataset(path) as f:
        a = f.attrs
        try:
            episodes = int(a["episodes"])
            frames = int(a["frames_per_episode"])
            fps = float(a["fps"])
            nodes, seed = int(a["nodes"]), int(a["seed"])
            package_version, created = str(a["package_version"]), str(a["created"])
        except (KeyError, TypeError, ValueError) as exc:
            raise _fail(path, f"corrupt dataset attributes ({first_line(exc)})") from None
        if not (fps > 0 and np.isfinite(fps)):
            raise _fail(path, f"corrupt dataset attribute 'fps' ({fps})")
        dropped = _json_attr(path, a, "dropped")
        if episodes == 0:  # written before collection refused to finish with nothing
            raise _fail(path, f"holds no episodes (every attempt was dropped: {dropped or 'no reasons recorded'}); "
                              "collect it again with --overwrite")
        return DatasetInfo(path=str(path), format_version=int(a["format_version"]), episodes=episodes,
                           frames=episodes * frames, frames_per_episode=frames, fps=fps, nodes=nodes,
                           cable=_json_attr(path, a, "cable"), seed=seed, duration_s=frames / fps,
                           dropped=dropped, package_version=package_version,
                           created=created, generator=_json_attr(path, a, "generator"))


def node_speed_stats(path: str | Path) -> dict[str, float]:
    """Median, 95th percentile and largest node speed over every node and frame of ``path``, m/s.

    The regime of a dataset: the paper ties the command bound to quasi-static (small) or dynamic
    (larger) motion, and the node speeds say which one the data shows.
    """
    # Every field is read, not just the velocities: `dloshape info` vouches for the whole file (NaN anywhere
    # is refused).
    speeds = np.concatenate([np.linalg.norm(episode["velocities"], axis=-1).ravel()
                             for episode in load_episodes(path)])
    median, p95 = np.percentile(speeds, [50, 95])
    return {"median": float(median), "p95": float(p95), "max": float(speeds.max())}


def load_episodes(path: str | Path, fields: tuple[str, ...] = EPISODE_FIELDS) -> list[dict[str, np.ndarray]]:
    """All episodes of a validated file, as a list of dicts of arrays (in file order).

    Raises:
        DataError: An unreadable episode, or one holding NaN or inf.
    """
    with open_dataset(path) as f:
        group = f["episodes"]
        try:
            keys = sorted(group.keys())
            episodes = [{name: group[key][name][()] for name in fields} for key in keys]
        except (OSError, KeyError) as exc:
            raise _fail(Path(path), f"corrupt episode data ({first_line(exc)})") from None
    for key, episode in zip(keys, episodes, strict=True):
        for name, values in episode.items():  # collection never writes NaN: such a file is damaged or foreign
            if not np.isfinite(values).all():
                raise _fail(Path(path), f"episode {key} holds NaN or inf in '{name}' (a damaged or foreign file; "
                                        "collect it again)")
    return episodes
