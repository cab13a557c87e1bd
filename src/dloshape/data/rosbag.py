"""ROS 2 bags in and out of the dataset format (optional extra ``dloshape[ros]``: ``rosbags``, no ROS needed).

One bag (a rosbag2 directory with MCAP storage: ROS 2's default since Iron, a plugin on Humble, and
what Foxglove opens natively) holds one episode; import reads MCAP and SQLite3 bags alike. Topics,
in ROS conventions (SI units, the ``world`` frame, header stamps at the dataset's rate, bag time = header stamp):

- ``/joint_states`` (``sensor_msgs/msg/JointState``): both arms' 12 joints, named ``left/<joint>`` and
  ``right/<joint>`` as in the simulated cell, positions (rad) and velocities (rad/s).
- ``/cable/nodes`` (``sensor_msgs/msg/PointCloud2``): the N nodes in order from the left gripper, one
  unorganised cloud (height 1, width N) of float32 fields ``x y z`` (m) and ``vx vy vz`` (m/s).
- ``/velocity_controller/commands`` (``std_msgs/msg/Float64MultiArray``, as ros2_control's
  joint-group velocity controller takes them): the 12 joint velocities U_t sent right after frame t.
- ``/dloshape/dataset`` (``std_msgs/msg/String``, once at the first stamp): the dataset's attributes
  as JSON (cable, fps, seed, ...), so that an exported bag imports back to the same dataset.

A bag recorded on a real cell needs only joint states and a node cloud of ``x y z`` (marker
tracks); commands default to the velocities measured between frames when the bag has none, and
missing velocities are taken by finite differences.
"""

from __future__ import annotations

import datetime
import json
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dloshape.core import N_JOINTS
from dloshape.data.store import load_episodes, read_info, write_dataset
from dloshape.errors import DataError, first_line

__all__ = ["BagTopics", "export_rosbag", "import_rosbag"]

FRAME_ID = "world"
_NODE_FIELDS = ("x", "y", "z", "vx", "vy", "vz")
_FLOAT32 = 7  # sensor_msgs/PointField FLOAT32
_JITTER = 0.1  # a stamp may stray this fraction of a period from the dataset's rate


@dataclass(frozen=True)
class BagTopics:
    """The topics a bag's episode lives on (the defaults are what :func:`export_rosbag` writes)."""

    joints: str = "/joint_states"
    nodes: str = "/cable/nodes"
    commands: str = "/velocity_controller/commands"
    dataset: str = "/dloshape/dataset"


def _joint_names() -> list[str]:
    from dloshape.sim.robots import RB5_850E, UR5E

    return [f"left/{j}" for j in UR5E.joint_names] + [f"right/{j}" for j in RB5_850E.joint_names]


def _typestore() -> Any:
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise DataError("ROS 2 bags need the rosbags package: pip install 'dloshape[ros]'") from None
    return get_typestore(Stores.ROS2_HUMBLE)


def export_rosbag(data: str | Path, out: str | Path, episodes: list[int] | None = None) -> list[Path]:
    """Write episodes of the dataset ``data`` as ROS 2 bags ``out/episode_<K>`` (one per episode).

    Args:
        data: A dloshape dataset file.
        out: The folder the bags go in (made if missing; an existing bag of the same name is refused).
        episodes: Which episodes, in file order (``None``: all).

    Returns:
        The bag directories written.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = _typestore()
    info = read_info(data)
    all_episodes = load_episodes(data)
    chosen = list(range(len(all_episodes))) if episodes is None else list(episodes)
    for k in chosen:
        if not 0 <= k < len(all_episodes):
            raise DataError(f"{data}: no episode {k} (it has {len(all_episodes)})")
    out = Path(out)
    for k in chosen:  # refused before anything is written
        if (out / f"episode_{k:06d}").exists():
            raise DataError(f"{out / f'episode_{k:06d}'} exists; remove it or choose another folder")
    out.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".partial-", dir=out))
    attrs = {**info.to_dict(), "path": str(Path(data).name)}
    names = _joint_names()
    types = store.types
    header_t, time_t = types["std_msgs/msg/Header"], types["builtin_interfaces/msg/Time"]
    field_t = types["sensor_msgs/msg/PointField"]
    fields = [field_t(name=name, offset=4 * i, datatype=_FLOAT32, count=1) for i, name in enumerate(_NODE_FIELDS)]
    layout = types["std_msgs/msg/MultiArrayLayout"](
        dim=[types["std_msgs/msg/MultiArrayDimension"](label="joints", size=N_JOINTS, stride=N_JOINTS)], data_offset=0)
    written = []
    topics = BagTopics()
    try:
        for k in chosen:
            episode = all_episodes[k]
            path = out / f"episode_{k:06d}"
            # written under a staging folder with its own name (its storage file is named after it), moved when complete
            partial = staging / path.name
            stamps = np.round(np.asarray(episode["time"], dtype=float) * 1e9).astype(np.int64)
            with Writer(partial, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
                c_meta = writer.add_connection(topics.dataset, "std_msgs/msg/String", typestore=store)
                c_joints = writer.add_connection(topics.joints, "sensor_msgs/msg/JointState", typestore=store)
                c_nodes = writer.add_connection(topics.nodes, "sensor_msgs/msg/PointCloud2", typestore=store)
                c_cmd = writer.add_connection(topics.commands, "std_msgs/msg/Float64MultiArray", typestore=store)
                meta = types["std_msgs/msg/String"](data=json.dumps({**attrs, "episode": k}))
                writer.write(c_meta, int(stamps[0]), store.serialize_cdr(meta, "std_msgs/msg/String"))
                n = episode["positions"].shape[1]
                for t, ns in enumerate(stamps):
                    header = header_t(stamp=time_t(sec=int(ns) // 10**9, nanosec=int(ns) % 10**9), frame_id=FRAME_ID)
                    joints = types["sensor_msgs/msg/JointState"](
                        header=header, name=names, position=episode["joint_positions"][t].astype(np.float64),
                        velocity=episode["joint_velocities"][t].astype(np.float64), effort=np.zeros(0))
                    cloud = np.concatenate([episode["positions"][t], episode["velocities"][t]], axis=1).astype("<f4")
                    nodes = types["sensor_msgs/msg/PointCloud2"](
                        header=header, height=1, width=n, fields=fields, is_bigendian=False, point_step=24,
                        row_step=24 * n, data=np.frombuffer(cloud.tobytes(), dtype=np.uint8), is_dense=True)
                    command = types["std_msgs/msg/Float64MultiArray"](layout=layout,
                                                                      data=episode["commands"][t].astype(np.float64))
                    writer.write(c_joints, int(ns), store.serialize_cdr(joints, "sensor_msgs/msg/JointState"))
                    writer.write(c_nodes, int(ns), store.serialize_cdr(nodes, "sensor_msgs/msg/PointCloud2"))
                    writer.write(c_cmd, int(ns), store.serialize_cdr(command, "std_msgs/msg/Float64MultiArray"))
            partial.rename(path)
            written.append(path)
    finally:  # an interrupted export leaves no half-written bag
        shutil.rmtree(staging, ignore_errors=True)
    return written


def _bag_paths(bags: list[str | Path]) -> list[Path]:
    """The bag directories named, a folder of bags standing for the bags in it (sorted)."""
    paths: list[Path] = []
    for bag in bags:
        bag = Path(bag)
        if not bag.exists():
            raise DataError(f"{bag}: no such bag")
        if (bag / "metadata.yaml").exists():
            paths.append(bag)
        else:
            inner = sorted(p for p in bag.iterdir() if (p / "metadata.yaml").exists()) if bag.is_dir() else []
            if not inner:
                raise DataError(f"{bag}: not a ROS 2 bag (no metadata.yaml) nor a folder of bags")
            paths.extend(inner)
    return paths


def _read_bag(path: Path, topics: BagTopics) -> dict[str, Any]:
    """The messages of one bag on ``topics``: stamps (ns) and arrays."""
    from rosbags.rosbag2 import Reader

    store = _typestore()
    out: dict[str, Any] = {"joints": [], "nodes": [], "commands": [], "meta": None}
    try:
        with Reader(path) as reader:
            present = {c.topic for c in reader.connections}
            for topic in (topics.joints, topics.nodes):
                if topic not in present:
                    raise DataError(f"{path}: no topic {topic} (it has {', '.join(sorted(present)) or 'none'})")
            wanted = [c for c in reader.connections
                      if c.topic in (topics.joints, topics.nodes, topics.commands, topics.dataset)]
            for conn, bag_ns, raw in reader.messages(connections=wanted):
                msg = store.deserialize_cdr(raw, conn.msgtype)
                if conn.topic == topics.dataset:
                    out["meta"] = json.loads(msg.data)
                elif conn.topic == topics.joints:
                    out["joints"].append((_header_ns(msg, bag_ns), list(msg.name), np.asarray(msg.position),
                                          np.asarray(msg.velocity)))
                elif conn.topic == topics.nodes:
                    out["nodes"].append((_header_ns(msg, bag_ns), _cloud(path, msg)))
                else:
                    stamp = _header_ns(msg, bag_ns) if hasattr(msg, "header") else bag_ns
                    out["commands"].append((stamp, np.asarray(msg.data, dtype=float)))
    except DataError:
        raise
    except Exception as exc:  # rosbags' own errors on a corrupt or foreign bag
        raise DataError(f"{path}: cannot read the bag ({type(exc).__name__}: {first_line(exc)})") from None
    return out


def _header_ns(msg: Any, fallback: int) -> int:
    stamp = msg.header.stamp
    ns = int(stamp.sec) * 10**9 + int(stamp.nanosec)
    return ns if ns > 0 or fallback == 0 else fallback


def _cloud(path: Path, msg: Any) -> np.ndarray:
    """(N, 3) or (N, 6) float array of a PointCloud2's x y z [vx vy vz]."""
    offsets = {f.name: (f.offset, f.datatype) for f in msg.fields}
    names = [n for n in _NODE_FIELDS if n in offsets]
    if names[:3] != ["x", "y", "z"]:
        raise DataError(f"{path}: the node cloud lacks x, y, z fields")
    if any(offsets[n][1] != _FLOAT32 for n in names):
        raise DataError(f"{path}: the node cloud's fields must be FLOAT32")
    count = int(msg.width) * int(msg.height)
    dtype = np.dtype({"names": names, "formats": [">f4" if msg.is_bigendian else "<f4"] * len(names),
                      "offsets": [offsets[n][0] for n in names], "itemsize": int(msg.point_step)})
    points = np.frombuffer(np.asarray(msg.data, dtype=np.uint8).tobytes(), dtype=dtype, count=count)
    return np.stack([points[n].astype(float) for n in names], axis=1)


def _episode(path: Path, bag: dict[str, Any], fps: float | None, names: list[str]) -> tuple[dict[str, Any], float]:
    """One episode's arrays from a bag's messages, framed by the node cloud's stamps; and its rate."""
    nodes = bag["nodes"]
    if len(nodes) < 2:
        raise DataError(f"{path}: {len(nodes)} node clouds; an episode needs at least 2 frames")
    stamps = np.array([s for s, _ in nodes], dtype=np.int64)
    if np.any(np.diff(stamps) <= 0):
        raise DataError(f"{path}: node cloud stamps are not increasing")
    counts = {c.shape[0] for _, c in nodes}
    if len(counts) > 1:
        raise DataError(f"{path}: node clouds have {sorted(counts)} nodes; every frame needs the same count")
    dt = np.diff(stamps) / 1e9
    rate = fps if fps is not None else 1 / float(np.median(dt))
    period = 1 / rate
    if abs(float(np.median(dt)) - period) > _JITTER * period:
        raise DataError(f"{path}: node clouds arrive at {1 / float(np.median(dt)):.3g} Hz, not the dataset's "
                        f"{rate:g} fps")
    gap = int(np.argmax(dt))
    if dt[gap] > (1 + _JITTER) * period:
        at = (stamps[gap] - stamps[0]) / 1e9
        raise DataError(f"{path}: a gap of {dt[gap]:.3g} s in the node clouds at t = {at:.3f} s (the period is "
                        f"{period:.3g} s)")
    clouds = np.stack([c for _, c in nodes])
    joints = bag["joints"]
    if not joints:
        raise DataError(f"{path}: no joint states")
    first_names = joints[0][1]
    order = _joint_order(path, first_names, names)
    j_stamps = np.array([s for s, *_ in joints], dtype=np.int64)
    pick = _nearest(path, "joint state", j_stamps, stamps, period)
    joint_positions = np.stack([np.asarray(joints[i][2], dtype=float)[order] for i in pick])
    velocities_given = all(len(joints[i][3]) == len(first_names) for i in pick)
    joint_velocities = np.stack([np.asarray(joints[i][3], dtype=float)[order] for i in pick]) if velocities_given \
        else np.gradient(joint_positions, period, axis=0)
    positions = clouds[..., :3]
    velocities = clouds[..., 3:6] if clouds.shape[-1] == 6 else np.gradient(positions, period, axis=0)
    if bag["commands"]:
        c_stamps = np.array([s for s, _ in bag["commands"]], dtype=np.int64)
        sizes = {c.shape for _, c in bag["commands"]}
        if sizes != {(N_JOINTS,)}:
            raise DataError(f"{path}: commands must hold {N_JOINTS} joint velocities, got sizes {sorted(sizes)}")
        commands = np.stack([bag["commands"][i][1] for i in _nearest(path, "command", c_stamps, stamps, period)])
    else:  # a real-cell recording without commands: what the joints did over each period
        commands = np.concatenate([np.diff(joint_positions, axis=0) / period, np.zeros((1, N_JOINTS))])
    time = (stamps - stamps[0]) / 1e9
    return {"positions": positions, "velocities": velocities, "joint_positions": joint_positions,
            "joint_velocities": joint_velocities, "commands": commands, "time": time}, rate


def _joint_order(path: Path, given: list[str], names: list[str]) -> np.ndarray:
    """Indices that put a JointState's joints in the cell's order (left arm, then right)."""
    if sorted(given) == sorted(names):
        return np.array([given.index(n) for n in names])
    if len(given) == N_JOINTS:  # unnamed or other names: taken in the message's order, left arm first
        return np.arange(N_JOINTS)
    raise DataError(f"{path}: joint states hold {len(given)} joints; the cell has {N_JOINTS} (left arm, then right)")


def _nearest(path: Path, what: str, have: np.ndarray, want: np.ndarray, period: float) -> np.ndarray:
    """For each stamp of ``want``, the index of the nearest stamp of ``have`` (within half a period)."""
    right = np.clip(np.searchsorted(have, want), 1, len(have) - 1) if len(have) > 1 else np.zeros(len(want), int)
    left = np.maximum(right - 1, 0)
    pick = np.where(np.abs(have[left] - want) <= np.abs(have[right] - want), left, right)
    worst = int(np.argmax(np.abs(have[pick] - want)))
    if abs(int(have[pick[worst]]) - int(want[worst])) > 0.5 * period * 1e9:
        raise DataError(f"{path}: no {what} within half a period of the node cloud at t = "
                        f"{(want[worst] - want[0]) / 1e9:.3f} s")
    return pick


def import_rosbag(bags: list[str | Path], out: str | Path, topics: BagTopics = BagTopics(),
                  cable: Any = None, fps: float | None = None) -> dict[str, Any]:
    """Turn ROS 2 bags (one episode each) into the dataset ``out``.

    Args:
        bags: Bag directories, or folders of them (as :func:`export_rosbag` writes).
        out: The dataset file to write (``.h5``).
        topics: Where the joint states, node clouds and commands are.
        cable: The :class:`~dloshape.sim.CableSpec` in the bags (``None``: the one an exported bag
            names; a recording without it needs one).
        fps: The rate the node clouds must keep (``None``: the exported bag's, else measured).

    Returns:
        A summary: episodes, frames per episode, fps, nodes, frames trimmed to the shortest episode.
    """
    from dloshape.cable_spec import CableSpec

    paths = _bag_paths(bags)
    names = _joint_names()
    episodes, rates, metas = [], [], []
    for path in paths:
        bag = _read_bag(path, topics)
        meta = bag["meta"]
        rate = fps if fps is not None else (float(meta["fps"]) if meta else None)
        episode, measured = _episode(path, bag, rate, names)
        episodes.append(episode)
        rates.append(measured)
        metas.append(meta)
    if cable is None:
        meta = next((m for m in metas if m), None)
        if meta is None:
            raise DataError("the bags do not name their cable; pass --cable")
        cable = CableSpec.from_dict(meta["cable"])
    nodes = {e["positions"].shape[1] for e in episodes}
    if nodes != {cable.n_nodes}:
        raise DataError(f"the bags' node clouds have {sorted(nodes)} nodes; cable {cable.name!r} has {cable.n_nodes}")
    rate = float(np.median(rates))
    if any(abs(r - rate) > _JITTER * rate for r in rates):
        raise DataError(f"the bags run at different rates ({', '.join(f'{r:.3g}' for r in rates)} Hz)")
    frames = min(len(e["time"]) for e in episodes)
    trimmed = sum(len(e["time"]) - frames for e in episodes)
    from dloshape import __version__

    first = metas[0] or {}
    attrs = {"cable": cable.to_dict(), "fps": rate, "seed": int(first.get("seed", 0)),
             # an exported bag keeps its dataset's generator (its motion and command bound), with where it went
             "generator": {**first.get("generator", {}), "source": "rosbag", "bags": [str(p) for p in paths],
                           **({"exported_from": first["path"]} if "path" in first else {})},
             "package_version": __version__, "created": datetime.datetime.now(datetime.timezone.utc).isoformat(),
             "nodes": cable.n_nodes, "frames_per_episode": frames, "dropped": {}, "episodes_requested": len(episodes)}
    rows = ({**{k: v[:frames] for k, v in e.items()}, "index": i, "seed_entropy": 0, "attempt": 0}
            for i, e in enumerate(episodes))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_dataset(out, attrs, rows, len(episodes))
    return {"out": str(out), "episodes": len(episodes), "frames_per_episode": frames, "fps": rate,
            "nodes": cable.n_nodes, "trimmed_frames": trimmed}
