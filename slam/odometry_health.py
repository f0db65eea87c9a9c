"""Frames on which odometry cannot be trusted, collected while mapping and reported as warnings.

KISS-ICP reports no failure of its own: on a featureless stretch (only ground: nothing pins the motion along
the road) or across dropped frames (a time and position gap the constant-velocity guess cannot bridge) it
returns a pose anyway. Both are cheap to spot from the input: the scan's surface normals and the stamps.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import open3d as o3d

from slam.config import OdometryConfig

_MIN_INTERVALS = 3  # frame intervals seen before the median period is trusted


def horizontal_constraint(points: np.ndarray, voxel: float) -> float:
    """How well a scan's surfaces pin the horizontal motion: the smaller eigenvalue of the mean outer product
    of the normals' horizontal parts. ~0.3 in a street with buildings, ~0.001 on bare ground."""
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).voxel_down_sample(voxel)
    if len(cloud.points) < 10:
        return 0.0
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(10))
    horizontal = np.asarray(cloud.normals)[:, :2]
    return float(np.linalg.eigvalsh(horizontal.T @ horizontal / len(horizontal))[0])


class OdometryHealth:
    """``check(index, stamp, scan)`` per tracked frame, ``skipped(index, reason)`` per bad one; ``warnings()``
    lists each problem once, with consecutive frames merged into ranges."""

    def __init__(self, config: OdometryConfig):
        self.config = config
        self.voxel = config.voxel_size or 1.0
        self.intervals: list[float] = []
        self.last: tuple[int, float] | None = None  # (index, stamp) of the previous tracked frame
        self.events: dict[str, list[tuple[int, str]]] = defaultdict(list)  # kind -> (frame, detail)
        self.featureless: list[tuple[int, float]] = []  # (frame, horizontal constraint)

    def check(self, index: int, stamp: float, scan: np.ndarray) -> None:
        if self.last is not None:
            previous, previous_stamp = self.last
            interval = stamp - previous_stamp
            if not interval > 0:
                self.events["stamp"].append((index, f"stamp {stamp:.3f} s is not after frame {previous}'s {previous_stamp:.3f} s"))
            elif len(self.intervals) >= _MIN_INTERVALS and interval > self.config.stamp_gap_factor * np.median(self.intervals):
                self.events["gap"].append(
                    (index, f"{interval:.2f} s after frame {previous} (median period {np.median(self.intervals):.2f} s)")
                )
            if interval > 0:
                self.intervals.append(interval)
        self.last = (index, stamp)
        constraint = horizontal_constraint(scan, self.voxel)
        if constraint < self.config.min_horizontal_constraint:
            self.featureless.append((index, constraint))

    def skipped(self, index: int, reason: str) -> None:
        self.events["skipped"].append((index, reason))

    def warnings(self) -> list[str]:
        out = [f"frame {i} skipped: {reason}" for i, reason in self.events["skipped"]]
        out += [f"frame {i}: {detail}: dropped frames? odometry may have lost track" for i, detail in self.events["gap"]]
        out += [f"frame {i}: {detail}" for i, detail in self.events["stamp"]]
        for first, last, worst in _ranges(self.featureless):
            frames = f"frame {first}" if first == last else f"frames {first}-{last}"
            out.append(
                f"{frames}: featureless scans (horizontal constraint down to {worst:.4f}, "
                f"below {self.config.min_horizontal_constraint}): "
                "odometry may slide along the road"
            )
        return out


def _ranges(events: list[tuple[int, float]]) -> list[tuple[int, int, float]]:
    """Consecutive frame indices merged: (first, last, the lowest value)."""
    out: list[tuple[int, int, float]] = []
    for index, value in events:
        if out and index == out[-1][1] + 1:
            first, _, worst = out[-1]
            out[-1] = (first, index, min(worst, value))
        else:
            out.append((index, index, value))
    return out
