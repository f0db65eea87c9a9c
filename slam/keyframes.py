"""Keyframe selection and local submaps.

A new keyframe starts after ``distance`` metres or ``rotation_deg`` degrees of motion since the last one.
Its submap is the last ``submap_frames`` deskewed scans (cropped to ``submap_max_range``), each placed by
odometry in the keyframe's own frame and voxelized together (voxel centroids); the first keyframes of a log,
with fewer scans before them, take the first ``submap_frames`` instead. Only those few scans are kept,
each already voxelized, so memory grows with the number of keyframes, never with raw scans. Each submap comes
with the largest deskew error of its scans (``Odometry.deskew_error_deg``): loop verification leaves out
submaps that a sharp turn's onset has bent.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from slam.config import KeyframeConfig
from slam.geometry import voxel_centroids
from slam.types import inv, pose_error, transform_points


class KeyframeSelector:
    """Decides when a keyframe starts and builds its submap from the recent scans."""

    def __init__(self, config: KeyframeConfig):
        self.config = config
        # (pose, points, deskew error in deg) of the recent scans
        self._recent: deque[tuple[np.ndarray, np.ndarray, float]] = deque(maxlen=config.submap_frames)
        self._last_keyframe_pose: np.ndarray | None = None
        self._taken = 0  # keyframes so far
        self._short: list[tuple[int, np.ndarray]] = []  # (keyframe number, pose): submaps of fewer scans
        # (keyframe number, submap, its deskew error): the short submaps that the last ``add_scan`` completed
        self.completed: list[tuple[int, np.ndarray, float]] = []

    def add_scan(self, pose: np.ndarray, points: np.ndarray, deskew_error_deg: float = 0.0) -> None:
        """Remember a deskewed scan (sensor frame, already voxelized at ``submap_voxel``: the mapping
        pipeline voxelizes each scan once for all its stages) at its odometry pose for the next submaps;
        ``deskew_error_deg``: how far its deskew's rotation missed the registered one."""
        near = np.einsum("ij,ij->i", points, points) <= self.config.submap_max_range**2
        self._recent.append((pose.copy(), points[near].astype(np.float32), float(deskew_error_deg)))
        self.completed = []
        if self._short and len(self._recent) == self.config.submap_frames:
            # At the start of a log the first keyframes found fewer scans before them; a one-scan submap is
            # sparse, and loops registered against it come out off by decimetres. They take the scans after them.
            self.completed = [(number, *self._submap(pose)) for number, pose in self._short]
            self._short = []

    def is_keyframe(self, pose: np.ndarray) -> bool:
        if self._last_keyframe_pose is None:
            return True
        translation, rotation = pose_error(self._last_keyframe_pose, pose)
        return translation >= self.config.distance or np.degrees(rotation) >= self.config.rotation_deg

    def take_keyframe(self, pose: np.ndarray) -> tuple[np.ndarray, float]:
        """Mark ``pose`` as the latest keyframe; returns its submap (M, 3) float32 in its own frame and the largest
        deskew error (deg) of its scans. A submap of fewer than ``submap_frames`` scans (the log's first frames)
        comes again, complete, in ``completed``."""
        self._last_keyframe_pose = pose.copy()
        if len(self._recent) < self.config.submap_frames:
            self._short.append((self._taken, pose.copy()))
        self._taken += 1
        return self._submap(pose)

    def _submap(self, pose: np.ndarray) -> tuple[np.ndarray, float]:
        """The recent scans in the frame of ``pose``, as voxel centroids, and their largest deskew error."""
        keyframe_T_world = inv(pose)
        parts = [transform_points(keyframe_T_world @ scan_pose, points) for scan_pose, points, _ in self._recent]
        # Voxel centroids here: five scans' points of a surface average out their range noise (simulated
        # kitti06: ATE 0.069 m, against 0.075 m with KISS-ICP's first point per voxel).
        cloud = voxel_centroids(np.concatenate(parts), self.config.submap_voxel)
        return np.asarray(cloud.points, dtype=np.float32), max(error for _, _, error in self._recent)
