"""Point-cloud geometry the stages share: Open3D clouds, voxelization and normals.

Two voxel filters, named for the point each keeps per occupied voxel:

- ``voxel_centroids``: the mean of the voxel's points (and of their normals, if any): Open3D's voxel grid. The
  mean of several scans' points of one surface averages out their range noise (keyframe submaps, the map cloud,
  ICP against the map, the odometry health check).
- ``first_point_per_voxel``: the first point that fell in the voxel, as measured: KISS-ICP's filter (its local
  map keeps points so), ~5x faster (the mapping pipeline's scan of every frame).
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
from kiss_icp.voxelization import voxel_down_sample


def point_cloud(points: np.ndarray) -> o3d.geometry.PointCloud:
    """An Open3D cloud of (N, 3) points (copied as float64)."""
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))


def voxel_centroids(cloud: np.ndarray | o3d.geometry.PointCloud, voxel: float) -> o3d.geometry.PointCloud:
    """One point per occupied ``voxel``-sized cell: the mean of its points. A cloud's normals are averaged too,
    which shortens them (unoriented normals can cancel): normalize them or estimate new ones."""
    cloud = cloud if isinstance(cloud, o3d.geometry.PointCloud) else point_cloud(cloud)
    return cloud.voxel_down_sample(voxel)


def first_point_per_voxel(points: np.ndarray, voxel: float) -> np.ndarray:
    """One point per occupied ``voxel``-sized cell: the first of its points, unchanged; (M, 3) float64."""
    return voxel_down_sample(np.asarray(points, dtype=np.float64), voxel)


def estimate_normals(cloud: o3d.geometry.PointCloud, radius: float | None, max_nn: int) -> o3d.geometry.PointCloud:
    """Unit normals (unoriented) of ``cloud``'s points, in place, from at most ``max_nn`` neighbours within
    ``radius`` (None: the ``max_nn`` nearest, however far); returns the cloud."""
    search = (
        o3d.geometry.KDTreeSearchParamKNN(max_nn)
        if radius is None
        else o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn)
    )
    cloud.estimate_normals(search)
    return cloud


def cloud_with_normals(
    points: np.ndarray, normal_radius: float, normals: np.ndarray | None = None
) -> o3d.geometry.PointCloud:
    """An Open3D cloud of ``points`` with the given unit normals (a submap's, kept with its keyframe), or with
    normals estimated from at most 20 neighbours within ``normal_radius`` when None."""
    cloud = point_cloud(points)
    if normals is None:
        return estimate_normals(cloud, normal_radius, 20)
    cloud.normals = o3d.utility.Vector3dVector(np.asarray(normals, dtype=np.float64))
    return cloud
