"""ROS 1 .bag files, ROS 2 bag folders (metadata.yaml + .db3/.mcap) and bare .mcap files via ``rosbags``.

Frames are the sensor_msgs/PointCloud2 messages of one topic. Opening indexes the message timestamps once;
``log[i]`` seeks to the i-th stamp, and sequential reads continue the open message stream.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.typesys import Stores, get_typestore

from slam.config import DataConfig
from slam.datasets.base import LoaderSpec
from slam.datasets.scans import TIME_FIELDS, make_frame, relative_times
from slam.types import DataError, Frame

POINTCLOUD2 = {"sensor_msgs/msg/PointCloud2", "sensor_msgs/PointCloud2"}
# sensor_msgs/PointField datatype codes -> numpy kinds
_POINTFIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def pointcloud2_to_arrays(msg, source: str) -> dict[str, np.ndarray]:
    """The fields of a PointCloud2 as a dict of 1-D arrays, honouring offsets, point_step, row_step and endianness."""
    endian = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for field in msg.fields:
        if field.datatype not in _POINTFIELD_TYPES:
            raise DataError(f"{source}: field {field.name!r} has unknown PointField datatype {field.datatype}")
        names.append(field.name)
        kind = endian + _POINTFIELD_TYPES[field.datatype]
        formats.append(kind if field.count <= 1 else (kind, (field.count,)))
        offsets.append(field.offset)
    if not {"x", "y", "z"} <= set(names):
        raise DataError(f"{source}: PointCloud2 without x, y, z fields (has {', '.join(names)})")
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": msg.point_step})
    data = np.asarray(msg.data, dtype=np.uint8)
    n_points = int(msg.width) * int(msg.height)
    row_bytes = int(msg.width) * int(msg.point_step)
    if n_points == 0:
        return {name: np.zeros(0, dtype=dtype[name]) for name in names}
    if msg.row_step < row_bytes or len(data) < int(msg.row_step) * (msg.height - 1) + row_bytes:
        raise DataError(
            f"{source}: PointCloud2 data holds {len(data)} bytes, too few for {msg.height}x{msg.width} points"
        )
    rows = np.lib.stride_tricks.as_strided(data, shape=(msg.height, row_bytes), strides=(msg.row_step, 1))
    cloud = np.ascontiguousarray(rows).view(dtype).reshape(-1)
    return {name: cloud[name] for name in names}


class RosbagLog:
    format = "rosbag"

    def __init__(self, path: Path, config: DataConfig):
        self.path = Path(path)
        self.config = config
        self.gt_poses = None
        try:
            self._reader = AnyReader([self.path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            self._reader.open()
        except (AnyReaderError, FileNotFoundError, ValueError, KeyError) as exc:
            raise DataError(f"{self.path}: not a readable ROS bag ({exc})") from None
        self.topic, connections = self._pick_topic(config.topic)
        self._connections = connections
        # One pass over the bag's index for the stamps; (stamp, k) finds the k-th message sharing a stamp.
        self._bag_stamps = np.array([t for _, t, _ in self._reader.messages(connections=connections)], dtype=np.int64)
        if len(self._bag_stamps) == 0:
            raise DataError(f"{self.path}: topic {self.topic} has no messages")
        first = np.searchsorted(self._bag_stamps, self._bag_stamps, side="left")
        self._rank_in_stamp = np.arange(len(self._bag_stamps)) - first
        self._stream = None
        self._stream_next = -1

    def _pick_topic(self, topic: str | None):
        clouds = sorted({c.topic for c in self._reader.connections if c.msgtype in POINTCLOUD2})
        if topic is None:
            if len(clouds) != 1:
                all_topics = ", ".join(f"{c.topic} ({c.msgtype})" for c in self._reader.connections) or "none"
                if not clouds:
                    raise DataError(f"{self.path}: no sensor_msgs/PointCloud2 topic; topics: {all_topics}")
                raise DataError(f"{self.path}: several PointCloud2 topics ({', '.join(clouds)}); pick one with --topic")
            topic = clouds[0]
        elif topic not in clouds:
            raise DataError(
                f"{self.path}: no PointCloud2 topic {topic!r}; PointCloud2 topics: {', '.join(clouds) or 'none'}"
            )
        return topic, [c for c in self._reader.connections if c.topic == topic]

    def __len__(self) -> int:
        return len(self._bag_stamps)

    def _raw_message(self, index: int):
        if index != self._stream_next:
            self._stream = self._reader.messages(connections=self._connections, start=int(self._bag_stamps[index]))
            for _ in range(self._rank_in_stamp[index]):
                next(self._stream)
        connection, _, raw = next(self._stream)
        self._stream_next = index + 1
        return connection, raw

    def __getitem__(self, index: int) -> Frame:
        if not -len(self) <= index < len(self):
            raise IndexError(f"frame {index} out of range for {len(self)} frames")
        index %= len(self)
        source = f"{self.path} ({self.topic} message {index})"
        connection, raw = self._raw_message(index)
        try:
            msg = self._reader.deserialize(raw, connection.msgtype)
        except AnyReaderError as exc:
            raise DataError(f"{source}: cannot decode the message ({exc})") from None
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        if stamp == 0.0:  # drivers that leave the header empty: the recording time
            stamp = 1e-9 * float(self._bag_stamps[index])
        fields = pointcloud2_to_arrays(msg, source)
        points = np.column_stack([fields[c].astype(np.float64) for c in "xyz"])
        field = lambda *options: next((fields[n] for n in options if n in fields), None)  # noqa: E731
        times = field(*TIME_FIELDS)
        return make_frame(
            points,
            stamp,
            self.config,
            source,
            intensity=field("intensity", "reflectivity"),
            ring=field("ring", "channel"),
            times=None if times is None else relative_times(times, stamp),
            foreign_rings=True,
        )

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # interpreter shutdown: the reader may already be gone
            pass


def detect(path: Path) -> bool:
    path = Path(path)
    if path.is_file():
        return path.suffix in (".bag", ".mcap")
    return path.is_dir() and (path / "metadata.yaml").is_file()


def open_rosbag(path: Path, config: DataConfig, sequence: str | None = None) -> RosbagLog:
    return RosbagLog(path, config)


SPEC = LoaderSpec(
    "rosbag", "ROS 1 .bag, ROS 2 bag folder (.db3/.mcap) or .mcap: sensor_msgs/PointCloud2", detect, open_rosbag
)
