"""Frames on which odometry cannot be trusted, collected while mapping and reported as warnings.

KISS-ICP reports no failure of its own: on a featureless stretch (only ground: nothing pins the motion along
the road) or across dropped frames (a time and position gap the constant-velocity guess cannot bridge) it
returns a pose anyway. Both are cheap to spot from the input: the scan's surface normals and the stamps.
When it does lose track, the output shows it: the frame-to-frame motion jumps to a speed, rotation rate or
velocity change no vehicle has (a scan from elsewhere, ICP in a wrong minimum), or ICP stays put while the
scene jumps (spliced logs: most of the scan, placed by the odometry, lands away from the previous scan). The
pipeline keeps KISS-ICP's poses; the warnings say which frames to distrust. The odometry repairs the commonest
case itself (``slam.odometry.RegistrationRescue``); the frames it repaired are listed too.
"""

from __future__ import annotations

from collections import defaultdict
from typing import TYPE_CHECKING

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from slam.config import OdometryConfig
from slam.geometry import estimate_normals, voxel_centroids
from slam.types import inv, transform_points

if TYPE_CHECKING:
    from slam.odometry import Rescue

_MIN_INTERVALS = 3  # frame intervals seen before the median period is trusted
_MATCH_SAMPLES = 1000  # scan points checked against the previous scan: the fraction to +-1.6 %, in ~1 ms


def horizontal_constraint(cloud: o3d.geometry.PointCloud) -> float:
    """How well a (voxelized) scan's surfaces pin the horizontal motion: the smaller eigenvalue of the mean
    outer product of the normals' horizontal parts. ~0.3 in a street with buildings, ~0.001 on bare ground."""
    if len(cloud.points) < 10:
        return 0.0
    estimate_normals(cloud, None, 10)
    horizontal = np.asarray(cloud.normals)[:, :2]
    return float(np.linalg.eigvalsh(horizontal.T @ horizontal / len(horizontal))[0])


class ScanContinuity:
    """``unmatched(points, pose)``: the share of a scan (voxelized, placed by its odometry pose) farther than
    ``match_distance`` from the previous scan. ~0.15 normally; most of the scan after a jump in the log that
    scan matching did not follow (spliced logs, a kidnapped sensor), where KISS-ICP stays put."""

    def __init__(self, config: OdometryConfig):
        self.config = config
        self.last: tuple[np.ndarray, cKDTree] | None = None  # the previous scan's pose and kd-tree

    def unmatched(self, points: np.ndarray, pose: np.ndarray) -> float:
        """0 for the first scan (and an empty one); ``points`` then become the previous scan."""
        fraction = self.fraction(points, pose)
        self.remember(points, pose)
        return fraction

    def fraction(self, points: np.ndarray, pose: np.ndarray) -> float:
        """``unmatched`` without remembering the scan: scores several poses of one scan (odometry rescue)."""
        if self.last is None or not len(points):
            return 0.0
        last_pose, last_tree = self.last
        sample = points[:: max(1, len(points) // _MATCH_SAMPLES)]
        distance, _ = last_tree.query(
            transform_points(inv(last_pose) @ pose, sample), distance_upper_bound=self.config.match_distance
        )
        return float(np.mean(np.isinf(distance)))

    def remember(self, points: np.ndarray, pose: np.ndarray) -> None:
        """``points`` placed by ``pose`` become the previous scan."""
        # An unbalanced tree builds in half the time and answers these queries as fast (one build per frame).
        self.last = (pose, cKDTree(points, balanced_tree=False, compact_nodes=False)) if len(points) else None


class OdometryHealth:
    """``check(index, stamp, scan, pose, rescue)`` per tracked frame (``pose``: its odometry pose, ``rescue``: the
    odometry's for it), ``skipped(index, reason)`` per bad one; ``warnings()`` lists each problem once, with
    consecutive frames merged into ranges."""

    def __init__(self, config: OdometryConfig):
        self.config = config
        self.voxel = config.voxel_size or 1.0
        self.intervals: list[float] = []
        self.last: tuple[int, float] | None = None  # (index, stamp) of the previous tracked frame
        self.events: dict[str, list[tuple[int, str]]] = defaultdict(list)  # kind -> (frame, detail)
        self.featureless: list[tuple[int, float]] = []  # (frame, horizontal constraint)
        self.last_pose: np.ndarray | None = None
        self.last_velocity: np.ndarray | None = None  # m/s, in the previous frame's axes
        self.jumps: list[tuple[int, float, float, float]] = []  # (frame, m/s, m/s^2, deg/s)
        self.continuity = ScanContinuity(config)
        self.unmatched: list[tuple[int, float]] = []  # (frame, fraction of its scan away from the previous one)
        self.rescues: list[tuple[int, Rescue]] = []

    def check(self, index: int, stamp: float, scan: np.ndarray, pose: np.ndarray, rescue: Rescue | None = None) -> None:
        if rescue is not None:
            self.rescues.append((index, rescue))
        if self.last is not None:
            previous, previous_stamp = self.last
            interval = stamp - previous_stamp
            if not interval > 0:
                self.events["stamp"].append(
                    (index, f"stamp {stamp:.3f} s is not after frame {previous}'s {previous_stamp:.3f} s")
                )
            else:
                self._check_motion(index, interval, pose)
                if len(self.intervals) >= _MIN_INTERVALS and interval > self.config.stamp_gap_factor * np.median(
                    self.intervals
                ):
                    self.events["gap"].append(
                        (
                            index,
                            f"{interval:.2f} s after frame {previous} (median period {np.median(self.intervals):.2f} s)",
                        )
                    )
                self.intervals.append(interval)
        cloud = voxel_centroids(scan, self.voxel)
        unmatched = self.continuity.unmatched(np.asarray(cloud.points), pose)
        if unmatched > self.config.max_unmatched_fraction:
            self.unmatched.append((index, unmatched))
        self.last, self.last_pose = (index, stamp), pose
        constraint = horizontal_constraint(cloud)
        if constraint < self.config.min_horizontal_constraint:
            self.featureless.append((index, constraint))

    def _check_motion(self, index: int, interval: float, pose: np.ndarray) -> None:
        """Speed, velocity change and rotation rate since the previous tracked frame against what a vehicle can do.
        Velocities are compared in each frame's own axes, so a turn is no velocity change."""
        delta = inv(self.last_pose) @ pose
        velocity = delta[:3, 3] / interval
        rotation = np.degrees(np.arccos(np.clip((np.trace(delta[:3, :3]) - 1.0) / 2.0, -1.0, 1.0))) / interval
        speed = float(np.linalg.norm(velocity))
        acceleration = (
            0.0 if self.last_velocity is None else float(np.linalg.norm(velocity - self.last_velocity)) / interval
        )
        self.last_velocity = velocity
        config = self.config
        if (
            speed > config.max_speed
            or acceleration > config.max_acceleration
            or rotation > config.max_rotation_rate_deg
        ):
            self.jumps.append((index, speed, acceleration, rotation))

    def skipped(self, index: int, reason: str) -> None:
        self.events["skipped"].append((index, reason))

    def warnings(self) -> list[str]:
        out = [f"frame {i} skipped: {reason}" for i, reason in self.events["skipped"]]
        out += [
            f"frame {i}: {detail}: dropped frames? odometry may have lost track" for i, detail in self.events["gap"]
        ]
        out += [f"frame {i}: {detail}" for i, detail in self.events["stamp"]]
        for frames, rows in _runs(self.featureless):
            worst = min(row[1] for row in rows)
            out.append(
                f"{frames}: featureless scans (horizontal constraint down to {worst:.4f}, "
                f"below {self.config.min_horizontal_constraint}): "
                "odometry may slide along the road"
            )
        for frames, rows in _runs(self.jumps):
            speed, acceleration, rotation = np.max([row[1:] for row in rows], axis=0)
            config = self.config
            out.append(
                f"{frames}: odometry jumped (up to {speed:.1f} m/s, {acceleration:.0f} m/s^2, {rotation:.0f} deg/s; limits "
                f"{config.max_speed:g} m/s, {config.max_acceleration:g} m/s^2, {config.max_rotation_rate_deg:g} deg/s): "
                "KISS-ICP probably lost track; its poses were kept, the map may be misaligned from here"
            )
        for frames, rows in _runs(self.unmatched):
            out.append(
                f"{frames}: registration failed ({max(row[1] for row in rows):.0%} of the scan lands farther than "
                f"{self.config.match_distance:g} m from the previous one, limit {self.config.max_unmatched_fraction:.0%}): "
                "the scene jumped or ICP stopped in a wrong minimum; the odometry poses were kept, "
                "the map may be misaligned from here"
            )
        for frames, rows in _runs(self.rescues):
            guesses = ", ".join(dict.fromkeys(rescue.guess for _, rescue in rows))
            out.append(
                f"{frames}: odometry rescued (the constant-velocity registration left up to "
                f"{max(rescue.unmatched_before for _, rescue in rows):.0%} of the scan unmatched; registered again "
                f"from {guesses}): a fast turn, a low frame rate or a gap in the log"
            )
        return out


def _runs(rows: list[tuple]) -> list[tuple[str, list[tuple]]]:
    """Rows whose first item (a frame index) follows the previous row's, grouped: ("frames A-B", rows)."""
    groups: list[list[tuple]] = []
    for row in rows:
        if groups and row[0] == groups[-1][-1][0] + 1:
            groups[-1].append(row)
        else:
            groups.append([row])
    return [(f"frame {g[0][0]}" if len(g) == 1 else f"frames {g[0][0]}-{g[-1][0]}", g) for g in groups]
