"""LiDAR odometry with the kiss-icp library: a stateful core that knows nothing of files."""

from __future__ import annotations

import numpy as np
from kiss_icp.config import KISSConfig
from kiss_icp.kiss_icp import KissICP

from slam.config import DataConfig, OdometryConfig
from slam.types import Frame


def kiss_config(odometry: OdometryConfig, data: DataConfig, has_times: bool) -> KISSConfig:
    config = KISSConfig()
    config.data.max_range = data.max_range
    config.data.min_range = data.min_range
    config.data.deskew = bool(odometry.deskew and has_times)
    config.mapping.voxel_size = odometry.voxel_size if odometry.voxel_size is not None else data.max_range / 100.0
    config.mapping.max_points_per_voxel = odometry.max_points_per_voxel
    config.adaptive_threshold.initial_threshold = odometry.initial_threshold
    config.adaptive_threshold.min_motion_th = odometry.min_motion_th
    return config


class Odometry:
    """``register_frame(frame) -> world_T_sensor`` (first frame at the identity)."""

    def __init__(self, odometry: OdometryConfig, data: DataConfig):
        self.odometry_config = odometry
        self.data_config = data
        self._icp: KissICP | None = None
        self.poses: list[np.ndarray] = []
        self.last_scan: np.ndarray = np.zeros((0, 3))

    def register_frame(self, frame: Frame) -> np.ndarray:
        if self._icp is None:  # deskew only when the log carries per-point time
            self._icp = KissICP(kiss_config(self.odometry_config, self.data_config, frame.times is not None))
        # KISS-ICP's deskew wants per-point stamps; it normalises them to the scan itself.
        stamps = frame.times if (frame.times is not None and self._icp.config.data.deskew) else np.array([])
        # KISS-ICP hands back the deskewed, range-cropped scan: submaps are built from it.
        self.last_scan, _ = self._icp.register_frame(frame.points, stamps)
        pose = self._icp.last_pose.copy()
        self.poses.append(pose)
        return pose

    @property
    def last_delta(self) -> np.ndarray:
        return np.eye(4) if self._icp is None else self._icp.last_delta.copy()
