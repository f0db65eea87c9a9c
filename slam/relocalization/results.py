"""Relocalization results: per-frame arrays, the summary figures, and the output folder.

The folder holds ``poses_kitti.txt``, ``poses_tum.txt`` (map frame), ``status.csv`` (one row per frame: status,
particle spread, fingerprint distance, x, y, yaw, mode weight), ``summary.json`` and ``config.yaml``.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from slam.atomic import atomic_folder
from slam.config import PipelineConfig, save_config
from slam.metrics import tracking_errors
from slam.relocalization.relocalizer import CONVERGED, LOST, TRACKING
from slam.trajectory_io import write_trajectory
from slam.types import pose_error, yaw_of

STATUS_FIELDS = ["frame", "stamp", "status", "particle_spread", "fingerprint_distance", "x", "y", "yaw", "mode_weight"]


@dataclass
class RelocResult:
    out: Path | None
    frames: np.ndarray  # log indices of the processed frames
    statuses: list[str]
    poses: np.ndarray  # (N, 4, 4) map frame
    stamps: np.ndarray
    particle_spread: np.ndarray
    mode_weight: np.ndarray
    fingerprint_distance: np.ndarray
    mcl_seconds: np.ndarray  # per searching frame
    travelled: np.ndarray  # odometry distance from the first frame, metres
    gt_poses: np.ndarray | None = None  # map frame, by the map's best-fit alignment (slam.sim.truth)
    map_consistent_gt_poses: np.ndarray | None = None  # GT through the nearest keyframe (slam.sim.truth)
    summary: dict = field(default_factory=dict)

    @property
    def localized(self) -> bool:
        return any(s in (CONVERGED, TRACKING) for s in self.statuses)


def summarize(result: RelocResult, max_fingerprint_distance: float) -> dict:
    """Figures for the summary table and summary.json."""
    statuses = np.array(result.statuses)
    n = len(statuses)
    converged_at = np.flatnonzero(statuses == CONVERGED)
    summary: dict = {
        "frames": n,
        "localized": bool(len(converged_at)),
        "verdict": "localized" if len(converged_at) else "cannot localize (no convergence in the mapped area)",
        "convergences": int(len(converged_at)),
        "lost": int(np.sum(statuses == LOST)),
        "tracking_share": float(np.mean(np.isin(statuses, [CONVERGED, TRACKING]))) if n else 0.0,
        "mcl_ms_per_frame": float(1000 * np.mean(result.mcl_seconds)) if len(result.mcl_seconds) else float("nan"),
        "plausible_fingerprint_distance": max_fingerprint_distance,
        "median_fingerprint_distance": float(np.median(result.fingerprint_distance)) if n else float("nan"),
    }
    if len(converged_at):
        first = int(converged_at[0])
        summary["convergence_frame"] = first
        summary["time_to_convergence_s"] = float(result.stamps[first] - result.stamps[0])
        summary["distance_to_convergence_m"] = float(result.travelled[first])
    if result.gt_poses is not None:
        tracked = np.isin(statuses, [CONVERGED, TRACKING])
        summary["gt"] = True
        if tracked.any():
            t, h = tracking_errors(result.gt_poses[tracked], result.poses[tracked])
            summary["tracking_median_error_m"] = float(np.median(t))
            summary["tracking_median_heading_error_deg"] = float(np.median(h))
            summary["tracking_share_below_0.1m_0.2deg"] = float(np.mean((t < 0.1) & (h < 0.2)))
            summary["tracking_share_below_1m_2deg"] = float(np.mean((t < 1.0) & (h < 2.0)))
    if result.map_consistent_gt_poses is not None and np.isin(statuses, [CONVERGED, TRACKING]).any():
        tracked = np.isin(statuses, [CONVERGED, TRACKING])
        t, h = tracking_errors(result.map_consistent_gt_poses[tracked], result.poses[tracked])
        summary["map_consistent_median_error_m"] = float(np.median(t))
        summary["map_consistent_median_heading_error_deg"] = float(np.median(h))
        summary["map_consistent_share_below_0.1m_0.2deg"] = float(np.mean((t < 0.1) & (h < 0.2)))
        errors = np.array([pose_error(g, p) for g, p in zip(result.map_consistent_gt_poses, result.poses)])
        rotation_deg = np.degrees(errors[:, 1])
        # The full 3-D rotation error, stricter than the heading: pitch and roll count too.
        summary["map_consistent_share_below_0.1m_0.2deg_3d"] = float(
            np.mean((errors[tracked, 0] < 0.1) & (rotation_deg[tracked] < 0.2))
        )
        # Success as the relocalization benchmark counts it: right from the first convergence to the end.
        after = slice(int(converged_at[0]), None)
        summary["map_consistent_held_after_convergence"] = bool(
            np.all((errors[after, 0] < 1.0) & (rotation_deg[after] < 2.0))
        )
    return summary


def write_results(out: Path | str, result: RelocResult, config: PipelineConfig, log_path: Path, map_path: Path) -> None:
    """The output folder, written atomically (``slam.atomic``): a failed run loses nothing."""
    with atomic_folder(out) as tmp:
        write_trajectory(tmp / "poses_kitti.txt", result.poses, format="kitti")
        write_trajectory(tmp / "poses_tum.txt", result.poses, result.stamps, format="tum")
        with open(tmp / "status.csv", "w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(STATUS_FIELDS)
            for i, (status, pose) in enumerate(zip(result.statuses, result.poses)):
                writer.writerow(
                    [result.frames[i], f"{result.stamps[i]:.6f}", status, f"{result.particle_spread[i]:.3f}",
                     f"{result.fingerprint_distance[i]:.4f}", f"{pose[0, 3]:.3f}", f"{pose[1, 3]:.3f}",
                     f"{yaw_of(pose):.5f}", f"{result.mode_weight[i]:.3f}"]
                )  # fmt: skip
        summary = {"log": str(log_path), "map": str(map_path), **result.summary}
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2))
        save_config(config, tmp)
