"""ROS 1 / ROS 2 (sqlite3, mcap) bags written with rosbags' own writers, read back as drive logs."""

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from slam.config import DataConfig
from slam.datasets import open_drive_log
from slam.datasets.registry import detect_format
from slam.types import DataError

CLOUD = "sensor_msgs/msg/PointCloud2"
N_RINGS, PER_RING = 8, 150


def _points(seed):
    rng = np.random.default_rng(seed)
    el = np.repeat(np.radians(np.linspace(-15, 10, N_RINGS)), PER_RING)  # bottom beam first, like Velodyne
    az = np.tile(np.linspace(0, 2 * np.pi, PER_RING, endpoint=False), N_RINGS)
    r = rng.uniform(3, 30, len(el))
    xyz = np.column_stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)])
    xyz[::97] = np.nan  # drivers mark missing returns with NaN
    return xyz, np.repeat(np.arange(N_RINGS), PER_RING)


def _cloud_msg(store, seed, stamp_ns, big_endian=False):
    """x y z intensity ring time with padding between fields and at the end of each point (point_step 32)."""
    xyz, ring = _points(seed)
    e = ">" if big_endian else "<"
    dtype = np.dtype(
        {
            "names": ["x", "y", "z", "intensity", "ring", "time"],
            "formats": [e + "f4", e + "f4", e + "f4", e + "f4", e + "u2", e + "f4"],
            "offsets": [0, 4, 8, 16, 20, 24],
            "itemsize": 32,
        }
    )
    cloud = np.zeros(len(xyz), dtype=dtype)
    for i, c in enumerate("xyz"):
        cloud[c] = xyz[:, i]
    cloud["intensity"] = seed
    cloud["ring"] = ring
    cloud["time"] = np.linspace(0, 0.1, len(xyz))
    PointField = store.types["sensor_msgs/msg/PointField"]
    fields = [
        PointField(name=n, offset=o, datatype=d, count=1)
        for n, o, d in [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 16, 7), ("ring", 20, 4), ("time", 24, 7)]
    ]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    seq = {"seq": 0} if "seq" in Header.__dataclass_fields__ else {}  # ROS 1 headers count messages
    return store.types[CLOUD](
        header=Header(stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id="velodyne", **seq),
        height=1,
        width=len(xyz),
        fields=fields,
        is_bigendian=big_endian,
        point_step=32,
        row_step=32 * len(xyz),
        data=cloud.view(np.uint8),
        is_dense=False,
    )


STAMPS = [1_700_000_000_000_000_000 + k * 100_000_000 for k in range(5)]


def _write(kind, path, topics=("/points",), big_endian=False):
    if kind == "ros1":
        store = get_typestore(Stores.ROS1_NOETIC)
        writer = Writer1(path)
        serialize = store.serialize_ros1
    else:
        store = get_typestore(Stores.ROS2_HUMBLE)
        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=plugin)
        serialize = store.serialize_cdr
    with writer:
        connections = [
            writer.add_connection(t, CLOUD if t != "/chatter" else "std_msgs/msg/String", typestore=store)
            for t in topics
        ]
        for k, stamp in enumerate(STAMPS):
            for topic, connection in zip(topics, connections):
                if topic == "/chatter":
                    msg = store.types["std_msgs/msg/String"](data="hi")
                    writer.write(connection, stamp, serialize(msg, "std_msgs/msg/String"))
                else:
                    writer.write(connection, stamp, serialize(_cloud_msg(store, k, stamp, big_endian), CLOUD))
    return path


@pytest.mark.parametrize("kind, name", [("ros1", "drive.bag"), ("sqlite3", "drive_db3"), ("mcap", "drive_mcap")])
def test_bag_round_trip(tmp_path, kind, name):
    path = _write(kind, tmp_path / name)
    assert detect_format(path) == "rosbag"
    log = open_drive_log(path)
    assert len(log) == 5 and log.topic == "/points" and log.gt_poses is None
    for k in [3, 0, 1, 2, 4, 2]:  # random access, then sequential
        frame = log[k]
        xyz, ring = _points(k)
        keep = np.isfinite(xyz).all(axis=1)
        np.testing.assert_allclose(frame.points, xyz[keep], atol=1e-5)  # NaNs dropped
        assert frame.stamp == pytest.approx(STAMPS[k] * 1e-9)
        assert np.array_equal(frame.ring, (N_RINGS - 1 - ring)[keep])  # renumbered: 0 = top beam
        assert np.all(frame.intensity == k)
        assert frame.times.max() == pytest.approx(0.1, abs=1e-6)


def test_big_endian_cloud(tmp_path):
    log = open_drive_log(_write("sqlite3", tmp_path / "be", big_endian=True))
    xyz, _ = _points(1)
    np.testing.assert_allclose(log[1].points, xyz[np.isfinite(xyz).all(axis=1)], atol=1e-5)


def test_bare_mcap_file(tmp_path):
    folder = _write("mcap", tmp_path / "m")
    mcap = next(folder.glob("*.mcap"))
    assert len(open_drive_log(mcap)) == 5


def test_topic_choice_and_errors(tmp_path):
    path = _write("ros1", tmp_path / "two.bag", topics=("/front", "/rear", "/chatter"))
    with pytest.raises(DataError, match="several PointCloud2 topics .*/front, /rear.*--topic"):
        open_drive_log(path)
    assert open_drive_log(path, DataConfig(topic="/rear")).topic == "/rear"
    with pytest.raises(DataError, match="no PointCloud2 topic '/top'"):
        open_drive_log(path, DataConfig(topic="/top"))
    chatter = _write("sqlite3", tmp_path / "chat", topics=("/chatter",))
    with pytest.raises(
        DataError, match=r"chat: no sensor_msgs/PointCloud2 topic; topics: /chatter \(std_msgs/msg/String\)"
    ):
        open_drive_log(chatter)


def test_garbage_bag(tmp_path):
    (tmp_path / "bad.bag").write_bytes(b"#ROSBAG V2.0\nnonsense")
    with pytest.raises(DataError, match="bad.bag: not a readable ROS bag"):
        open_drive_log(tmp_path / "bad.bag")
