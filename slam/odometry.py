"""LiDAR odometry with the kiss-icp library: a stateful core that knows nothing of files.

Poses and deskewed scans refer to the frame's *stamp* (per-point ``times`` are relative to it), the
instant ground truth and every other stage use. KISS-ICP's own deskew cannot give that: it normalises
the per-point times to [0, 1] over the sweep, spreads the whole motion since the previous frame over
them and expresses the scan (and so the pose) at the sweep's *last* point. With a 10 Hz sensor that
puts poses ~0.1 s of motion (1 m at 10 m/s) after their stamp, and on a thinned log (``--frames ::2``)
it also over-deskews by the thinning factor. Both made loop closures between submaps disagree with
ground truth by 0.4-3 m / 2-17 deg on revisits in the other direction. So the scan is deskewed here
to its stamp with KISS-ICP's constant-velocity model, scaled by the real time between frames, and
KISS-ICP registers the already deskewed scan.
"""

from __future__ import annotations

import numpy as np
from kiss_icp.config import KISSConfig
from kiss_icp.kiss_icp import KissICP
from scipy.spatial.transform import Rotation

from slam.config import DataConfig, OdometryConfig
from slam.types import Frame


def kiss_config(odometry: OdometryConfig, data: DataConfig) -> KISSConfig:
    config = KISSConfig()
    config.data.max_range = data.max_range
    config.data.min_range = data.min_range
    config.data.deskew = False  # done by deskew_to_stamp (see the module docstring)
    config.mapping.voxel_size = odometry.voxel_size if odometry.voxel_size is not None else data.max_range / 100.0
    config.mapping.max_points_per_voxel = odometry.max_points_per_voxel
    config.adaptive_threshold.initial_threshold = odometry.initial_threshold
    config.adaptive_threshold.min_motion_th = odometry.min_motion_th
    return config


def deskew_to_stamp(points: np.ndarray, times: np.ndarray, velocity_delta: np.ndarray, delta_seconds: float) -> np.ndarray:
    """Points fired ``times`` seconds after the stamp, moved into the sensor frame at the stamp.

    ``velocity_delta``: the sensor's motion (4x4, previous frame -> its successor) over ``delta_seconds``;
    a point at time t sees the fraction t / delta_seconds of it (rotation by scaled rotation vector,
    translation scaled linearly: the constant-velocity model)."""
    unique, inverse = np.unique(times, return_inverse=True)  # a spinning LiDAR fires column by column
    fraction = unique / delta_seconds
    rotations = Rotation.from_rotvec(fraction[:, None] * Rotation.from_matrix(velocity_delta[:3, :3]).as_rotvec())
    matrices = rotations.as_matrix()[inverse]
    return np.einsum("nij,nj->ni", matrices, points) + fraction[inverse, None] * velocity_delta[:3, 3]


class Odometry:
    """``register_frame(frame) -> world_T_sensor`` at the frame's stamp (first frame at the identity)."""

    def __init__(self, odometry: OdometryConfig, data: DataConfig):
        self.odometry_config = odometry
        self.data_config = data
        self._icp = KissICP(kiss_config(odometry, data))
        self.poses: list[np.ndarray] = []
        self.last_scan: np.ndarray = np.zeros((0, 3))  # the deskewed, range-cropped scan (sensor frame at the stamp)
        self._stamps: list[float] = []

    def _frame_interval(self) -> float:
        """Seconds between the last two frames (the span of ``last_delta``)."""
        if len(self._stamps) >= 2 and np.isfinite(self._stamps[-1] - self._stamps[-2]) and self._stamps[-1] > self._stamps[-2]:
            return self._stamps[-1] - self._stamps[-2]
        return self.data_config.frame_period

    def register_frame(self, frame: Frame) -> np.ndarray:
        points = frame.points
        if self.odometry_config.deskew and frame.times is not None and len(self.poses) >= 2:
            points = deskew_to_stamp(points, frame.times, self._icp.last_delta, self._frame_interval())
        self.last_scan, _ = self._icp.register_frame(points, np.array([]))
        pose = self._icp.last_pose.copy()
        self.poses.append(pose)
        self._stamps.append(float(frame.stamp))
        return pose

    @property
    def last_delta(self) -> np.ndarray:
        return self._icp.last_delta.copy()
