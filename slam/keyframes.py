"""Keyframe selection and local submaps.

A new keyframe starts after ``distance`` metres or ``rotation_deg`` degrees of motion since the last one.
Its submap is the last ``submap_frames`` deskewed scans (cropped to ``submap_max_range``), each placed by
odometry in the keyframe's own frame and voxelized together (voxel centroids). Only those few scans are kept,
each already voxelized, so memory grows with the number of keyframes, never with raw scans.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import open3d as o3d
from kiss_icp.voxelization import voxel_down_sample

from slam.config import KeyframeConfig
from slam.types import inv, pose_error, transform_points


def cloud_with_normals(
    points: np.ndarray, normal_radius: float, normals: np.ndarray | None = None
) -> o3d.geometry.PointCloud:
    """An Open3D cloud of ``points`` with the given unit normals (a submap's, kept with its keyframe), or with
    normals estimated from at most 20 neighbours within ``normal_radius`` when None."""
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    if normals is None:
        cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=normal_radius, max_nn=20))
    else:
        cloud.normals = o3d.utility.Vector3dVector(np.asarray(normals, dtype=np.float64))
    return cloud


def voxelize(points: np.ndarray, voxel: float) -> np.ndarray:
    """One point per voxel, the first, as KISS-ICP keeps its map: ~5x faster than Open3D's voxel grid, which
    averages each voxel. For one scan per frame; a keyframe's submap averages (``take_keyframe``)."""
    return voxel_down_sample(np.asarray(points, dtype=np.float64), voxel)


class KeyframeSelector:
    """Decides when a keyframe starts and builds its submap from the recent scans."""

    def __init__(self, config: KeyframeConfig):
        self.config = config
        self._recent: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=config.submap_frames)  # (pose, points)
        self._last_keyframe_pose: np.ndarray | None = None

    def add_scan(self, pose: np.ndarray, points: np.ndarray) -> None:
        """Remember a deskewed scan (sensor frame, already voxelized at ``submap_voxel``: the mapping
        pipeline voxelizes each scan once for all its stages) at its odometry pose for the next submaps."""
        near = np.einsum("ij,ij->i", points, points) <= self.config.submap_max_range**2
        self._recent.append((pose.copy(), points[near].astype(np.float32)))

    def is_keyframe(self, pose: np.ndarray) -> bool:
        if self._last_keyframe_pose is None:
            return True
        translation, rotation = pose_error(self._last_keyframe_pose, pose)
        return translation >= self.config.distance or np.degrees(rotation) >= self.config.rotation_deg

    def take_keyframe(self, pose: np.ndarray) -> np.ndarray:
        """Mark ``pose`` as the latest keyframe; returns its submap (M, 3) float32 in its own frame."""
        self._last_keyframe_pose = pose.copy()
        keyframe_T_world = inv(pose)
        parts = [transform_points(keyframe_T_world @ scan_pose, points) for scan_pose, points in self._recent]
        # Voxel centroids here: five scans' points of a surface average out their range noise (simulated
        # kitti06: ATE 0.069 m, against 0.075 m with KISS-ICP's first point per voxel).
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.concatenate(parts).astype(np.float64)))
        return np.asarray(cloud.voxel_down_sample(self.config.submap_voxel).points, dtype=np.float32)
