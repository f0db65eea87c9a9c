"""LiDAR odometry with the kiss-icp library: a stateful core that knows nothing of files.

Poses and deskewed scans refer to the frame's *stamp* (per-point ``times`` are relative to it), the
instant ground truth and every other stage use. KISS-ICP's own deskew cannot give that: it normalises
the per-point times to [0, 1] over the sweep, spreads the whole motion since the previous frame over
them and expresses the scan (and so the pose) at the sweep's *last* point. With a 10 Hz sensor that
puts poses ~0.1 s of motion (1 m at 10 m/s) after their stamp, and on a thinned log (``--frames ::2``)
it also over-deskews by the thinning factor. Both made loop closures between submaps disagree with
ground truth by 0.4-3 m / 2-17 deg on revisits in the other direction.

So the scan is deskewed here with KISS-ICP's constant-velocity model, scaled by the real time between
frames, to the *middle* of its sweep; KISS-ICP registers that scan, and its pose (and the scan) are then
moved back to the stamp. Mid-sweep, because the velocity used to deskew comes from the previous poses:
a velocity error then only bends the scan, whereas deskewing to the sweep start also shifts the whole
scan by half the error, which shifts the next pose, the next velocity, and so on. At 10 Hz that loop
oscillated with growing amplitude (0.5 m / 1.5 m steps for 1 m, diverging within 40 frames).
"""

from __future__ import annotations

import numpy as np
from kiss_icp.config import KISSConfig
from kiss_icp.kiss_icp import KissICP
from scipy.spatial.transform import Rotation

from slam.config import DataConfig, OdometryConfig
from slam.types import Frame, inv, transform_points


def kiss_config(odometry: OdometryConfig, data: DataConfig) -> KISSConfig:
    config = KISSConfig()
    config.data.max_range = data.max_range
    config.data.min_range = data.min_range
    config.data.deskew = False  # done by deskew_scan (see the module docstring)
    config.mapping.voxel_size = odometry.voxel_size if odometry.voxel_size is not None else data.max_range / 100.0
    config.mapping.max_points_per_voxel = odometry.max_points_per_voxel
    config.adaptive_threshold.initial_threshold = odometry.initial_threshold
    config.adaptive_threshold.min_motion_th = odometry.min_motion_th
    return config


def scaled_motion(motion: np.ndarray, fraction: float) -> np.ndarray:
    """The constant-velocity share ``fraction`` of ``motion`` (4x4): rotation vector and translation scaled."""
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(fraction * Rotation.from_matrix(motion[:3, :3]).as_rotvec()).as_matrix()
    out[:3, 3] = fraction * motion[:3, 3]
    return out


def deskew_scan(
    points: np.ndarray, times: np.ndarray, motion: np.ndarray, seconds: float, reference: float = 0.0
) -> np.ndarray:
    """Points fired ``times`` seconds after the stamp, moved into the sensor frame at ``reference`` seconds
    after the stamp (0: the stamp itself).

    ``motion``: the sensor's motion (4x4, previous frame -> its successor) over ``seconds``; a point at time
    t sees the fraction (t - reference) / seconds of it (the constant-velocity model, ``scaled_motion``)."""
    fraction = (np.asarray(times, dtype=float) - reference) / seconds
    rotvec = Rotation.from_matrix(motion[:3, :3]).as_rotvec()
    angle = float(np.linalg.norm(rotvec))
    if angle <= 1e-12:
        return points + fraction[:, None] * motion[:3, 3]
    # Every point turns about the same axis: in axes whose z is that axis the turn is a 2D rotation of x, y.
    # Coordinates as contiguous rows (3, N) rather than strided columns: 124k points in 4 ms, against 15.5 ms
    # for Rodrigues' formula with np.cross and 10 ms for the same turn on (N, 3) columns (one BLAS thread).
    z = rotvec / angle
    x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    axes = np.stack([x, np.cross(z, x), z])  # rows: the axis frame's unit vectors
    u, v, w = axes @ points.T
    cos, sin = np.cos(fraction * angle), np.sin(fraction * angle)
    turned = np.empty((3, len(points)))
    np.multiply(u, cos, out=turned[0])
    turned[0] -= v * sin
    np.multiply(u, sin, out=turned[1])
    turned[1] += v * cos
    turned[2] = w
    turned += np.outer(axes @ motion[:3, 3], fraction)
    return turned.T @ axes


class _KissICP(KissICP):
    """KISS-ICP that keeps the scan it voxelized for its local map: the mapping pipeline's submaps reuse it."""

    last_downsampled: np.ndarray = np.zeros((0, 3))

    def voxelize(self, iframe):
        source, self.last_downsampled = super().voxelize(iframe)
        return source, self.last_downsampled


class Odometry:
    """``register_frame(frame) -> world_T_sensor`` at the frame's stamp (first frame at the identity)."""

    def __init__(self, odometry: OdometryConfig, data: DataConfig):
        self.odometry_config = odometry
        self.data_config = data
        self._icp = _KissICP(kiss_config(odometry, data))
        self.downsample_voxel = 0.5 * self._icp.config.mapping.voxel_size  # KISS-ICP's voxel for its map
        self.poses: list[np.ndarray] = []
        self._stamps: list[float] = []
        self._scan = np.zeros((0, 3))  # the last deskewed, range-cropped scan, sensor frame at mid-sweep ...
        self._stamp_T_reference = np.eye(4)  # ... and that frame in the stamp's

    def _frame_interval(self) -> float:
        """Seconds between the last two frames (the span of ``last_delta``)."""
        if (
            len(self._stamps) >= 2
            and np.isfinite(self._stamps[-1] - self._stamps[-2])
            and self._stamps[-1] > self._stamps[-2]
        ):
            return self._stamps[-1] - self._stamps[-2]
        return self.data_config.frame_period

    def register_frame(self, frame: Frame) -> np.ndarray:
        points, stamp_T_reference = frame.points, np.eye(4)
        if self.odometry_config.deskew and frame.times is not None and len(frame.times):
            velocity, seconds = self._icp.last_delta, self._frame_interval()  # identity for the first two frames
            reference = 0.5 * float(frame.times.min() + frame.times.max())  # mid-sweep (see the module docstring)
            points = deskew_scan(points, frame.times, velocity, seconds, reference)
            stamp_T_reference = scaled_motion(velocity, reference / seconds)
        self._scan, _ = self._icp.register_frame(points, np.array([]))
        self._stamp_T_reference = stamp_T_reference
        pose = self._icp.last_pose @ inv(stamp_T_reference)
        self.poses.append(pose)
        self._stamps.append(float(frame.stamp))
        return pose

    @property
    def last_scan(self) -> np.ndarray:
        """The last deskewed, range-cropped scan (N, 3), sensor frame at the stamp."""
        return transform_points(self._stamp_T_reference, self._scan)

    @property
    def last_scan_downsampled(self) -> np.ndarray:
        """``last_scan`` as KISS-ICP voxelized it for its map: one point per ``downsample_voxel`` voxel."""
        return transform_points(self._stamp_T_reference, self._icp.last_downsampled)

    @property
    def last_delta(self) -> np.ndarray:
        """Motion between the last two frames' stamps (previous -> last; identity before two frames)."""
        return inv(self.poses[-2]) @ self.poses[-1] if len(self.poses) >= 2 else np.eye(4)
