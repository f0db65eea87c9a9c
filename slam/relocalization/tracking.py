"""Fine pose from ICP against the prior map's cloud, and frame-by-frame tracking with failure detection.

Coarse to fine as in the paper: the MCL pose seeds point-to-plane ICP (open3d) of the current scan against
the map, which gives the 6-DoF pose; tracking then predicts by odometry and corrects by ICP against the
map's keyframe submaps around the pose: a gated pass on a coarse scan, then a short sharpening pass.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from slam.config import RelocConfig
from slam.geometry import cloud_with_normals, estimate_normals, voxel_centroids
from slam.types import inv, pose_error, transform_points

# Points whose normal is this far from vertical are structure (walls, poles, trunks): the ground matches at
# any heading, so only structure tells headings apart.
_STRUCTURE_MAX_NORMAL_Z = 0.7
# Refinements from different heading peaks that end this close (degrees; metres: track_max_jump) are one answer.
_AGREEMENT_DEG = 3.0


# Keyframe i's submap in its own frame: points (n, 3) and their unit normals (None: estimated here).
SubmapSource = Callable[[int], tuple[np.ndarray, np.ndarray | None]]


@dataclass(frozen=True)
class Registration:
    pose: np.ndarray  # world_T_sensor after ICP
    fitness: float  # share of scan points with a map point within the correspondence distance
    rmse: float  # inlier RMSE, metres


class MapRegistration:
    """ICP of scans against the prior map.

    The target is the map around the pose: the submaps of the ``local_map_keyframes`` keyframes nearest to it
    when ``submap`` is given (each placed by its keyframe pose, with the normals of its dense points: the
    map's own, estimated here for a map without them; better planes than the voxelized global cloud gives),
    else the global map cloud cropped to ``local_map_radius``. Overlapping submaps repeat the same surfaces,
    so their union is voxelized at ``icp_voxel``: Open3D builds a kd-tree of the target on every ICP call.
    The target is rebuilt only when the pose's nearest keyframes are no longer all in it (its nearer half:
    a new target every few keyframes of travel, not on every frame).
    """

    def __init__(
        self,
        map_cloud: np.ndarray,
        config: RelocConfig,
        keyframe_poses: np.ndarray | None = None,
        submap: SubmapSource | None = None,
    ):
        if len(map_cloud) == 0:
            raise ValueError("the prior map's cloud is empty")
        self.config = config
        self._map_cloud = map_cloud
        use_submaps = submap is not None and keyframe_poses is not None and config.local_map_keyframes > 0
        self.keyframe_poses = keyframe_poses if use_submaps else None
        self._submap = submap
        self._keyframe_xy = cKDTree(keyframe_poses[:, :2, 3]) if use_submaps else None
        self._submaps: dict[int, o3d.geometry.PointCloud] = {}
        self._target: tuple[tuple[int, ...], o3d.geometry.PointCloud] | None = None
        self._structure_tree: tuple[tuple[int, ...], cKDTree] | None = None  # (submaps of the target, tree)

    @cached_property
    def _global_map(self) -> tuple[o3d.geometry.PointCloud, cKDTree]:
        """The global cloud with normals and its xy kd-tree: only tracking without submaps reads them, and they grow
        with the map (a 3-session town map: 2.9 s and 39 MiB), so they are built on first use."""
        cloud = np.asarray(self._map_cloud)
        return cloud_with_normals(cloud, 3.0 * self.config.icp_voxel), cKDTree(cloud[:, :2])

    def local_map(self, center_xy: np.ndarray) -> o3d.geometry.PointCloud:
        if self._keyframe_xy is None:
            cloud, tree_xy = self._global_map
            return cloud.select_by_index(tree_xy.query_ball_point(center_xy, self.config.local_map_radius))
        k = min(self.config.local_map_keyframes, self._keyframe_xy.n)
        _, nearest = self._keyframe_xy.query(center_xy, k=k)
        nearest = np.atleast_1d(nearest).tolist()
        if self._target is None or not set(nearest[: max(1, k // 2)]) <= set(self._target[0]):
            key = tuple(sorted(nearest))
            union = o3d.geometry.PointCloud()
            for i in key:
                union += self._placed_submap(i)
            target = voxel_centroids(union, self.config.icp_voxel)
            target.normalize_normals()  # voxelizing averages the normals of a voxel
            self._submaps = {i: self._submaps[i] for i in key}  # keep only the submaps in use
            self._target = (key, target)
        return self._target[1]

    def _placed_submap(self, i: int) -> o3d.geometry.PointCloud:
        if i not in self._submaps:
            points, normals = self._submap(i)
            cloud = cloud_with_normals(points, 3.0 * self.config.icp_voxel, normals)
            self._submaps[i] = cloud.transform(self.keyframe_poses[i])
        return self._submaps[i]

    def prepare_scan(self, points: np.ndarray) -> o3d.geometry.PointCloud:
        """A scan as ICP against the map takes it: its voxel centroids."""
        return voxel_centroids(points, self.config.icp_voxel)

    def register(
        self, scan: o3d.geometry.PointCloud, initial: np.ndarray, distances: tuple[float, ...], max_iteration: int = 30
    ) -> Registration:
        """Point-to-plane ICP from ``initial`` with shrinking correspondence distances (the last one scores);
        each pass ends after ``max_iteration`` or once fitness and RMSE settle (``icp_relative_change``)."""
        target = self.local_map(initial[:2, 3])
        if len(target.points) < 3:
            return Registration(initial, 0.0, np.inf)
        pose = initial
        estimation = o3d.pipelines.registration.TransformationEstimationPointToPlane()
        change = self.config.icp_relative_change
        criteria = o3d.pipelines.registration.ICPConvergenceCriteria(change, change, max_iteration)
        for distance in distances:
            result = o3d.pipelines.registration.registration_icp(scan, target, distance, pose, estimation, criteria)
            pose = np.asarray(result.transformation).copy()
        return Registration(pose, float(result.fitness), float(result.inlier_rmse) if result.fitness > 0 else np.inf)

    def refine(self, points: np.ndarray, initial: np.ndarray) -> Registration:
        """Relocalization: the MCL pose may be metres and degrees off, so start wide and shrink."""
        c = self.config.icp_max_correspondence
        return self.register(self.prepare_scan(points), initial, (4.0 * c, 2.0 * c, c))

    def sharpen(self, scan: o3d.geometry.PointCloud, pose: np.ndarray) -> np.ndarray:
        """One more ICP pass at ``track_fine_correspondence`` from a pose the gates accepted (they judged the
        wider pass; this one only sharpens it): a few iterations, it starts converged. Unchanged when the
        option is off."""
        if self.config.track_fine_correspondence is None:
            return pose
        return self.register(
            scan, pose, (self.config.track_fine_correspondence,), self.config.track_sharpen_iterations
        ).pose

    def accepts(self, registration: Registration) -> bool:
        return registration.fitness >= self.config.track_min_fitness and registration.rmse <= self.config.icp_max_rmse

    def find_heading(self, points: np.ndarray, pose_at_yaw: Callable[[float], np.ndarray]) -> Registration | None:
        """Global heading at a known position: score ``heading_steps`` yaws by the share of the scan's
        structure points near map structure, refine the best separate peaks by ICP, and accept the best
        refinement only when no other one that ends elsewhere passes ICP's gates with a structure fit within
        ``heading_margin`` of it (a symmetric street gives two such answers: wait for more travel).

        ``pose_at_yaw(yaw)``: the 6-DoF start pose at the converged position with that heading.
        Returns the refined registration, or None when no heading is certain.
        """
        c = self.config
        scan = self.prepare_scan(points)
        estimate_normals(scan, 3.0 * c.icp_voxel, 20)
        structure = scan.select_by_index(
            np.flatnonzero(np.abs(np.asarray(scan.normals)[:, 2]) < _STRUCTURE_MAX_NORMAL_Z)
        )
        if len(structure.points) < 10:
            return None
        target = self.local_map(pose_at_yaw(0.0)[:2, 3])
        tree = self._structure_of(target)
        rng = np.random.default_rng(0)  # a fixed subsample: the same scan gives the same verdict
        sample = np.asarray(structure.points)
        sample = sample[rng.choice(len(sample), min(len(sample), c.heading_samples), replace=False)]
        yaws = np.arange(c.heading_steps) * (2.0 * np.pi / c.heading_steps)
        scores = np.array([
            np.mean(np.isfinite(tree.query(transform_points(pose_at_yaw(yaw), sample), distance_upper_bound=c.heading_radius)[0]))
            for yaw in yaws
        ])  # fmt: skip
        peaks = np.flatnonzero((scores >= np.roll(scores, 1)) & (scores >= np.roll(scores, -1)))
        peaks = peaks[np.argsort(-scores[peaks])][: c.heading_hypotheses]
        distances = (4.0 * c.icp_max_correspondence, 2.0 * c.icp_max_correspondence, c.icp_max_correspondence)
        refinements = []
        for peak in peaks:
            refined = self.register(scan, pose_at_yaw(yaws[peak]), distances)
            score = o3d.pipelines.registration.evaluate_registration(
                structure, target, c.icp_max_correspondence, refined.pose
            )
            refinements.append((score.fitness, self.accepts(refined), refined))
        passing = [item for item in refinements if item[1] and item[0] >= c.heading_min_fitness]
        if not passing:
            return None
        best_fitness, _, best = max(passing, key=lambda item: item[0])
        for fitness, accepted, other in refinements:
            t, r = pose_error(best.pose, other.pose)
            if t <= c.track_max_jump and np.degrees(r) <= _AGREEMENT_DEG:
                continue
            # Another answer that passes ICP's gates and fits nearly as well (a symmetric street): wait for more travel.
            if accepted and fitness * c.heading_margin > best_fitness:
                return None
        return best

    def _structure_of(self, target: o3d.geometry.PointCloud) -> cKDTree:
        """kd-tree of the target's structure points, cached while the submaps making the target stay the same."""
        key = self._target[0] if self._keyframe_xy is not None else None
        if key is not None and self._structure_tree is not None and self._structure_tree[0] == key:
            return self._structure_tree[1]
        normals_z = np.abs(np.asarray(target.normals)[:, 2])
        tree = cKDTree(np.asarray(target.points)[normals_z < _STRUCTURE_MAX_NORMAL_Z])
        if key is not None:
            self._structure_tree = (key, tree)
        return tree


@dataclass(frozen=True)
class TrackStep:
    pose: np.ndarray
    fitness: float
    ok: bool
    lost: bool


class PoseTracker:
    """Odometry prediction corrected by ICP against the local map.

    A frame fails when ICP fitness is below ``track_min_fitness``, the RMSE above ``icp_max_rmse`` or the
    correction jumps more than ``track_max_jump`` from the odometry prediction; a failed frame keeps the
    prediction. ``failures_to_lost`` consecutive failures: lost.
    """

    def __init__(self, registration: MapRegistration, config: RelocConfig, pose: np.ndarray):
        self.registration = registration
        self.config = config
        self.pose = pose
        self.motion = np.eye(4)  # the last map-tracked frame-to-frame motion
        self.failures = 0

    def track(self, points: np.ndarray, odometry_delta: np.ndarray) -> TrackStep:
        """Predict by odometry; when that fails the gates, by the last tracked motion (odometry can diverge
        where the scene is degenerate for scan-to-scan matching, while the map still pins the pose)."""
        # Coarser than relocalization's scan: odometry predicts the pose closely, and on simulated KITTI
        # routes the share of frames tracked within 0.1 m / 0.2 deg stayed the same at a third of the ICP cost.
        scan = voxel_centroids(points, self.config.track_voxel)
        for delta in (odometry_delta, self.motion):
            predicted = self.pose @ delta
            result = self.registration.register(scan, predicted, (self.config.icp_max_correspondence,))
            jump = float(np.linalg.norm(result.pose[:3, 3] - predicted[:3, 3]))
            ok = self.registration.accepts(result) and jump <= self.config.track_max_jump
            if ok:
                break
        previous = self.pose
        self.pose = self.registration.sharpen(scan, result.pose) if ok else self.pose @ odometry_delta
        self.motion = inv(previous) @ self.pose if ok else self.motion
        self.failures = 0 if ok else self.failures + 1
        return TrackStep(self.pose, result.fitness, ok, self.failures >= self.config.failures_to_lost)
