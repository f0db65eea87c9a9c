"""The start of a drive, registered again against the keyframes of its next seconds.

KISS-ICP starts from an empty local map: while it holds a few scans, their ground rings, which move with the
sensor, pull each registration towards no motion, and along a featureless street the first frames slide. The
odometry keeps that offset between the first frames and the rest for good: 3.6 m over the first 20 frames of the
training family's KITTI 00 stretch, most of its map's ATE. A few seconds later the keyframes' submaps cover the
place where the drive started, so at the end of mapping each of the first frames' scans (deskewed, as the
odometry registered it) is registered once against the submaps of the keyframes a few seconds after it (Open3D
point-to-plane ICP, from its odometry pose), and a frame that fits takes the pose found (``repaired_start``), if
the start moved at all: where it had not slid, the registration's own error would only replace good odometry poses
with rougher ones.
The drive's first frame stays where it was: where its pose changed, every pose moves with it (``reanchored``).
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from slam.config import StartRepairConfig
from slam.geometry import cloud_with_normals, point_cloud
from slam.types import Keyframe, inv, transform_points


def repaired_start(
    scans: dict[int, np.ndarray],
    stamps: np.ndarray,
    poses: np.ndarray,
    keyframes: list[Keyframe],
    keyframe_poses: np.ndarray,
    config: StartRepairConfig,
) -> dict[int, np.ndarray]:
    """Frame index -> its pose registered against the later keyframes, for the start frames that fit; none when
    their median shift from the odometry is within ``config.min_median_shift`` (the start had not slid).

    ``scans``: the start frames' scans (sensor frame at the stamp) by frame index; ``stamps``, ``poses``: every
    frame's stamp and odometry pose; ``keyframe_poses``: the keyframes' poses in the same frame."""
    keyframe_stamps = np.array([keyframe.stamp for keyframe in keyframes])
    repaired, targets = {}, {}  # targets: one cloud per window of keyframes, which consecutive frames share
    for index, scan in scans.items():
        after = stamps[index] + config.target_after
        window = np.flatnonzero((keyframe_stamps >= after) & (keyframe_stamps <= after + config.target_span))
        if not len(window) or not len(scan):
            continue
        reference = window[0]
        key = (int(window[0]), int(window[-1]))
        if key not in targets:
            targets[key] = _submaps(keyframes, keyframe_poses, window, reference)
        target = targets[key]
        registration = o3d.pipelines.registration.registration_icp(
            point_cloud(scan),
            target,
            config.max_correspondence,
            inv(keyframe_poses[reference]) @ poses[index],
            o3d.pipelines.registration.TransformationEstimationPointToPlane(),
            o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=config.icp_iterations),
        )
        if registration.fitness >= config.min_fitness:
            repaired[index] = keyframe_poses[reference] @ registration.transformation
    shifts = [np.linalg.norm((inv(poses[index]) @ pose)[:3, 3]) for index, pose in repaired.items()]
    return repaired if shifts and np.median(shifts) > config.min_median_shift else {}


def _submaps(keyframes: list[Keyframe], poses: np.ndarray, window: np.ndarray, reference: int):
    """The window's submaps with their normals (estimated once per keyframe while mapping), in the reference
    keyframe's frame."""
    points, normals = [], []
    for j in window:
        move = inv(poses[reference]) @ poses[j]
        points.append(transform_points(move, keyframes[j].submap))
        normals.append(np.asarray(keyframes[j].normals, dtype=np.float64) @ move[:3, :3].T)
    return cloud_with_normals(np.concatenate(points), 0.0, np.concatenate(normals))


def reanchored(poses: np.ndarray, repaired: dict[int, np.ndarray], first: int) -> tuple[np.ndarray, np.ndarray]:
    """(every pose with the repaired ones in place, the correction applied to all of them): the poses are
    re-expressed so that frame ``first`` keeps its pose."""
    correction = poses[first] @ inv(repaired[first]) if first in repaired else np.eye(4)
    out = poses.copy()
    for index, pose in repaired.items():
        out[index] = pose
    return correction @ out, correction
