"""Trajectory accuracy: ATE after SE(3) alignment, RPE at a frame delta, KITTI relative drift (devkit definition)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
from kiss_icp.metrics import sequence_error
from scipy.spatial.transform import Rotation

from slam.types import heading_error, inv


@dataclass(frozen=True)
class ATE:
    rmse: float  # metres, positions after alignment
    mean: float
    median: float
    max: float
    rotation_rmse_deg: float
    alignment: np.ndarray  # 4x4 gt_T_est applied to the estimate


@dataclass(frozen=True)
class RPE:
    delta: int  # frames
    translation_rmse: float  # metres
    rotation_rmse_deg: float


@dataclass(frozen=True)
class Drift:
    translation_percent: float  # average over all 100..800 m segments, as the KITTI devkit reports it
    rotation_deg_per_m: float


def _check_pair(gt: np.ndarray, est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    gt, est = np.asarray(gt, dtype=np.float64), np.asarray(est, dtype=np.float64)
    if gt.shape != est.shape or gt.ndim != 3 or gt.shape[1:] != (4, 4):
        raise ValueError(f"expected two (T, 4, 4) pose stacks of the same length, got {gt.shape} and {est.shape}")
    if len(gt) == 0:
        raise ValueError("empty trajectories")
    return gt, est


def trajectory_length(poses: np.ndarray) -> float:
    """Travelled distance along the positions, metres."""
    positions = np.asarray(poses)[:, :3, 3]
    return float(np.linalg.norm(np.diff(positions, axis=0), axis=1).sum())


def align_se3(gt: np.ndarray, est: np.ndarray) -> np.ndarray:
    """The rigid transform (no scale) that best maps the estimated positions onto the ground truth (Umeyama)."""
    gt, est = _check_pair(gt, est)
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(est[:, :3, 3]))
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(gt[:, :3, 3]))
    pairs = o3d.utility.Vector2iVector(np.repeat(np.arange(len(gt))[:, None], 2, axis=1))
    estimation = o3d.pipelines.registration.TransformationEstimationPointToPoint(with_scaling=False)
    return np.asarray(estimation.compute_transformation(source, target, pairs))


def absolute_trajectory_error(gt: np.ndarray, est: np.ndarray, align: bool = True) -> ATE:
    gt, est = _check_pair(gt, est)
    alignment = align_se3(gt, est) if align and len(gt) >= 3 else np.eye(4)
    aligned = alignment @ est
    errors = np.linalg.norm(aligned[:, :3, 3] - gt[:, :3, 3], axis=1)
    rotation = _angles_deg(np.swapaxes(gt[:, :3, :3], 1, 2) @ aligned[:, :3, :3])
    return ATE(
        rmse=float(np.sqrt(np.mean(errors**2))),
        mean=float(errors.mean()),
        median=float(np.median(errors)),
        max=float(errors.max()),
        rotation_rmse_deg=float(np.sqrt(np.mean(rotation**2))),
        alignment=alignment,
    )


def relative_pose_error(gt: np.ndarray, est: np.ndarray, delta: int = 1) -> RPE:
    """RMSE of inv(gt_i^-1 gt_{i+d}) est_i^-1 est_{i+d} over all i."""
    gt, est = _check_pair(gt, est)
    if not 1 <= delta < len(gt):
        raise ValueError(f"RPE delta {delta} needs 1 <= delta < {len(gt)} (the trajectory length)")
    gt_rel = inv(gt[:-delta]) @ gt[delta:]
    est_rel = inv(est[:-delta]) @ est[delta:]
    error = inv(gt_rel) @ est_rel
    return RPE(
        delta=delta,
        translation_rmse=float(np.sqrt(np.mean(np.sum(error[:, :3, 3] ** 2, axis=1)))),
        rotation_rmse_deg=float(np.sqrt(np.mean(_angles_deg(error[:, :3, :3]) ** 2))),
    )


def kitti_drift(gt: np.ndarray, est: np.ndarray) -> Drift | None:
    """KITTI relative drift over 100, 200, ..., 800 m segments (devkit definition); None below 100 m of travel."""
    gt, est = _check_pair(gt, est)
    if trajectory_length(gt) <= 100.0:
        return None
    translation_percent, rotation_deg_per_m = sequence_error(gt, est)  # kiss-icp's port of the devkit
    return Drift(float(translation_percent), float(rotation_deg_per_m))


def _angles_deg(rotations: np.ndarray) -> np.ndarray:
    return np.degrees(np.linalg.norm(Rotation.from_matrix(rotations).as_rotvec(), axis=1))


def tracking_errors(truth: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position error (m) and heading error (deg) per pose, as the paper's tracking accuracy counts them."""
    position = np.linalg.norm(truth[:, :3, 3] - poses[:, :3, 3], axis=1)
    heading = np.degrees([heading_error(g, p) for g, p in zip(truth, poses)]).reshape(-1)
    return position, heading
