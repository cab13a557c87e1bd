"""ROS 2 bags: a dataset exported and imported back is the same; a real cell's bag is checked on the way in."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbags.rosbag2 import Reader, Writer
from rosbags.typesys import Stores, get_typestore

from dloshape import CABLES, DataError
from dloshape.cli import main
from dloshape.data.rosbag import import_rosbag
from dloshape.data.store import load_episodes, read_info

STORE = get_typestore(Stores.ROS2_HUMBLE)


def test_export_then_import_gives_the_same_episodes(tiny_data: Path, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["export", str(tiny_data), "--rosbag", str(tmp_path / "bags"), "--episodes", "1", "3"]) == 0
    bags = sorted(p.name for p in (tmp_path / "bags").iterdir())
    assert bags == ["episode_000001", "episode_000003"]
    # what a ROS user sees: the standard message types, header stamps at the dataset's rate
    info = read_info(tiny_data)
    with Reader(tmp_path / "bags" / "episode_000001") as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types == {"/joint_states": "sensor_msgs/msg/JointState", "/cable/nodes": "sensor_msgs/msg/PointCloud2",
                         "/velocity_controller/commands": "std_msgs/msg/Float64MultiArray",
                         "/dloshape/dataset": "std_msgs/msg/String"}
        joints = [STORE.deserialize_cdr(raw, c.msgtype) for c, _, raw in reader.messages()
                  if c.topic == "/joint_states"]
    assert len(joints) == info.frames_per_episode
    assert joints[0].name[0].startswith("left/") and joints[0].name[-1].startswith("right/")
    assert joints[0].header.frame_id == "world"
    stamps = np.array([j.header.stamp.sec + 1e-9 * j.header.stamp.nanosec for j in joints])
    np.testing.assert_allclose(np.diff(stamps), 1 / info.fps, atol=1e-9)
    capsys.readouterr()
    out = tmp_path / "back.h5"
    assert main(["import", str(tmp_path / "bags"), "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] == 2 and summary["fps"] == info.fps and summary["trimmed_frames"] == 0
    original, back = load_episodes(tiny_data), load_episodes(out)
    for k, episode in zip((1, 3), back, strict=True):
        for name, values in episode.items():
            np.testing.assert_allclose(values, original[k][name], rtol=0, atol=1e-9, err_msg=name)
    back_info = read_info(out)
    assert back_info.cable == info.cable and back_info.generator["motion"] == info.generator["motion"]


def _real_bag(path: Path, stamps_s: np.ndarray, n_nodes: int, names: list[str] | None = None,
              sizes: list[int] | None = None) -> Path:
    """A bag as a real cell records it: joint states and a marker cloud (x y z), no commands, no dataset topic."""
    types = STORE.types
    field = types["sensor_msgs/msg/PointField"]
    fields = [field(name=a, offset=4 * i, datatype=7, count=1) for i, a in enumerate("xyz")]
    names = names or [f"j{i}" for i in range(12)]
    rng = np.random.default_rng(0)
    with Writer(path, version=8) as writer:
        cj = writer.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=STORE)
        cn = writer.add_connection("/markers", "sensor_msgs/msg/PointCloud2", typestore=STORE)
        for k, t in enumerate(stamps_s):
            ns = round((100 + t) * 1e9)  # a wall-clock epoch, as a real recording has
            header = types["std_msgs/msg/Header"](stamp=types["builtin_interfaces/msg/Time"](sec=ns // 10**9,
                                                  nanosec=ns % 10**9), frame_id="world")
            q = 0.1 * k * np.ones(len(names))
            msg = types["sensor_msgs/msg/JointState"](header=header, name=names, position=q, velocity=np.zeros(0),
                                                      effort=np.zeros(0))
            writer.write(cj, ns, STORE.serialize_cdr(msg, "sensor_msgs/msg/JointState"))
            n = (sizes or [n_nodes] * len(stamps_s))[k]
            points = rng.normal(size=(n, 3)).astype("<f4")
            cloud = types["sensor_msgs/msg/PointCloud2"](header=header, height=1, width=n, fields=fields,
                                                        is_bigendian=False, point_step=12, row_step=12 * n,
                                                        data=np.frombuffer(points.tobytes(), np.uint8), is_dense=True)
            writer.write(cn, ns, STORE.serialize_cdr(cloud, "sensor_msgs/msg/PointCloud2"))
    return path


TOPICS = ["/joint_states", "/markers", "/commands"]


def test_a_real_cells_bag_imports_with_its_rate_and_differenced_velocities(tmp_path: Path) -> None:
    from dloshape.data.rosbag import BagTopics

    n = CABLES["original"].n_nodes
    bag = _real_bag(tmp_path / "run1", np.arange(10) * 0.2, n)
    summary = import_rosbag([bag], tmp_path / "real.h5", BagTopics(joints="/joint_states", nodes="/markers",
                                                                   commands="/commands"), cable=CABLES["original"])
    assert summary["fps"] == pytest.approx(5.0) and summary["frames_per_episode"] == 10
    episode = load_episodes(tmp_path / "real.h5")[0]
    np.testing.assert_allclose(episode["joint_velocities"], 0.5, atol=1e-5)  # 0.1 rad per 0.2 s
    np.testing.assert_allclose(episode["commands"][:-1], 0.5, atol=1e-5)
    np.testing.assert_allclose(episode["time"], np.arange(10) * 0.2, atol=1e-9)


@pytest.mark.parametrize(("stamps", "sizes", "cli", "message"), [
    (np.r_[np.arange(5) * 0.2, 1.4 + np.arange(5) * 0.2], None, [], "a gap of 0.6 s in the node clouds at t = 0.800"),
    (np.arange(10) * 0.1, None, ["--fps", "5"], "node clouds arrive at 10 Hz, not the dataset's 5 fps"),
    (np.arange(10) * 0.2, [24] * 5 + [23] * 5, [], "node clouds have [23, 24] nodes"),
    (np.arange(10) * 0.2, [20] * 10, [], "node clouds have [20] nodes; cable 'original' has 24"),
])
def test_rates_gaps_and_node_counts_are_checked(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                stamps: np.ndarray, sizes: list[int] | None, cli: list[str],
                                                message: str) -> None:
    bag = _real_bag(tmp_path / "run", stamps, 24, sizes=sizes)
    code = main(["import", str(bag), "--topics", *TOPICS, "--cable", "original", "--out", str(tmp_path / "x.h5"),
                 *cli])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err and message in err, err
    assert not (tmp_path / "x.h5").exists()


def test_a_bag_without_its_topics_or_its_cable_is_refused(tmp_path: Path) -> None:
    bag = _real_bag(tmp_path / "run", np.arange(4) * 0.2, 24)
    with pytest.raises(DataError, match="no topic /cable/nodes"):
        import_rosbag([bag], tmp_path / "x.h5")
    from dloshape.data.rosbag import BagTopics

    with pytest.raises(DataError, match="pass --cable"):
        import_rosbag([bag], tmp_path / "x.h5", BagTopics(nodes="/markers"))
