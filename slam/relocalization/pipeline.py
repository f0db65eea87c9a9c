"""Relocalization in a prior map: MCL on LocNet matches, ICP refinement, tracking (paper Sec. III-C).

``Relocalizer`` is the per-frame state machine and knows nothing of files; ``RelocalizationPipeline`` reads
the log, runs odometry and the fingerprinter, and writes the results.

Status per frame:
  searching  MCL has not converged (or ICP refused its pose); the pose is the mean of the particles' dominant mode
  converged  the frame MCL converged and ICP against the map accepted the refined pose
  tracking   odometry prediction corrected by ICP against the local map
  lost       tracking failed ``failures_to_lost`` frames in a row; MCL spreads globally again
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Protocol

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from slam.config import PipelineConfig, RelocConfig, save_config
from slam.datasets.base import DriveLog, FrameRange
from slam.datasets.scans import iter_frames
from slam.metrics import tracking_errors
from slam.odometry import Odometry
from slam.odometry_health import ScanContinuity
from slam.relocalization.mcl import ParticleFilter
from slam.relocalization.tracking import MapRegistration, PoseTracker, SubmapSource
from slam.threads import frame_loop_threads
from slam.trajectory_io import write_trajectory
from slam.types import DataError, Frame, inv, pose_error, se2_to_se3, transform_points, yaw_of
from slam.viz import Visualizer

SEARCHING, CONVERGED, TRACKING, LOST = "searching", "converged", "tracking", "lost"
STATUS_FIELDS = ["frame", "stamp", "status", "particle_spread", "fingerprint_distance", "x", "y", "yaw", "mode_weight"]


class Fingerprinter(Protocol):
    weights_sha256: str | None

    def __call__(self, frame: Frame) -> np.ndarray: ...


@dataclass(frozen=True)
class FrameState:
    status: str
    pose: np.ndarray  # best estimate, world_T_sensor in the map frame
    particle_spread: float  # of the particles' dominant mode, metres (nan while tracking: the particles are not used)
    fingerprint_distance: float  # to the nearest map fingerprint
    mcl_seconds: float  # time of the MCL update this frame (0 while tracking)
    mode_weight: float = np.nan  # the dominant mode's share of the particle weight (nan while tracking)


def plausible_fingerprint_distance(fingerprints: np.ndarray, config: RelocConfig) -> float:
    """Matches farther than this are not observations: out of the mapped area, or a changed scene.

    Default: ``fingerprint_gate_factor`` x the 95th percentile of each map fingerprint's distance to its
    nearest other map fingerprint (the spread of same-place matches within the map).
    """
    if config.max_fingerprint_distance is not None:
        return config.max_fingerprint_distance
    if len(fingerprints) < 2:
        return np.inf
    distances, _ = cKDTree(fingerprints).query(fingerprints, k=2)
    return float(config.fingerprint_gate_factor * np.percentile(distances[:, 1], 95))


class Relocalizer:
    """Global localization then tracking against a prior map given as plain arrays."""

    def __init__(
        self,
        keyframe_poses: np.ndarray,
        fingerprints: np.ndarray,
        map_cloud: np.ndarray,
        config: RelocConfig,
        submap: SubmapSource | None = None,
    ):
        """``submap(i)``: keyframe i's local cloud in its own frame and its normals (the ICP target); None: the map cloud."""
        self.config = config
        self.keyframe_poses = np.asarray(keyframe_poses, dtype=float)
        self.fingerprint_index = cKDTree(np.asarray(fingerprints, dtype=float))
        self.max_fingerprint_distance = plausible_fingerprint_distance(np.asarray(fingerprints, float), config)
        self._keyframe_xy = cKDTree(self.keyframe_poses[:, :2, 3])
        self.filter = ParticleFilter(config, self.keyframe_poses[:, :2, 3])
        self.registration = MapRegistration(map_cloud, config, self.keyframe_poses, submap)
        self.tracker: PoseTracker | None = None

    def match(self, fingerprint: np.ndarray) -> tuple[np.ndarray | None, float]:
        """Top-k map keyframe positions within the plausible distance (None: no observation), best distance."""
        k = min(self.config.top_k, self.fingerprint_index.n)
        distances, indices = self.fingerprint_index.query(np.asarray(fingerprint, dtype=float), k=k)
        distances, indices = np.atleast_1d(distances), np.atleast_1d(indices)
        plausible = distances <= self.max_fingerprint_distance
        observed = self.keyframe_poses[indices[plausible], :2, 3] if plausible.any() else None
        return observed, float(distances[0])

    def pose_from_particles(self, x: float, y: float, yaw: float) -> np.ndarray:
        """SE(2) estimate lifted to 6-DoF: z, roll and pitch from the nearest keyframe."""
        _, nearest = self._keyframe_xy.query([x, y])
        keyframe = self.keyframe_poses[nearest]
        pose = se2_to_se3(x, y, yaw - yaw_of(keyframe)) @ keyframe  # rotate the keyframe's attitude about z
        pose[:3, 3] = [x, y, keyframe[2, 3]]
        return pose

    def step(self, points: np.ndarray, fingerprint: np.ndarray, odometry_delta: np.ndarray | None) -> FrameState:
        observed, distance = self.match(fingerprint)
        if self.tracker is not None:
            return self._track(points, odometry_delta, distance)
        start = time.perf_counter()
        delta = None if odometry_delta is None else (odometry_delta[0, 3], odometry_delta[1, 3], yaw_of(odometry_delta))
        estimate = self.filter.step(delta, observed)
        seconds = time.perf_counter() - start
        pose = self.pose_from_particles(estimate.x, estimate.y, estimate.yaw)
        refined = self._converge(points, estimate, pose)
        if refined is not None:
            self.tracker = PoseTracker(self.registration, self.config, refined)
            return FrameState(CONVERGED, refined, estimate.spread, distance, seconds, estimate.weight)
        return FrameState(SEARCHING, pose, estimate.spread, distance, seconds, estimate.weight)

    def _converge(self, points: np.ndarray, estimate, pose: np.ndarray) -> np.ndarray | None:
        """The 6-DoF pose once MCL has converged and ICP against the map confirms it (None: not yet).

        Full convergence (position and heading) seeds ICP with the particles' heading; a converged position
        alone seeds the heading search. Either way the gates guard against a confident wrong pose: a wrong
        place does not fit the map, and ICP may not move the pose far from the particles.
        """
        if self.filter.converged:
            refined, reach = self.registration.refine(points, pose), 2.0 * self.config.converged_spread
            refined = refined if self.registration.accepts(refined) else None
        elif self.config.heading_search and self.filter.position_converged:
            at_yaw = lambda yaw: self.pose_from_particles(estimate.x, estimate.y, yaw)  # noqa: E731
            refined, reach = self.registration.find_heading(points, at_yaw), self.config.heading_spread
        else:
            return None
        if refined is None or np.linalg.norm(refined.pose[:2, 3] - pose[:2, 3]) > reach:
            return None
        return refined.pose

    def lose(self) -> None:
        """Forget the pose (a jump in the log): the next frames search globally."""
        self.tracker = None
        self.filter.spread_globally()

    def _track(self, points: np.ndarray, odometry_delta: np.ndarray | None, distance: float) -> FrameState:
        step = self.tracker.track(points, np.eye(4) if odometry_delta is None else odometry_delta)
        if not step.lost:
            return FrameState(TRACKING, step.pose, np.nan, distance, 0.0)
        self.lose()
        return FrameState(LOST, step.pose, np.nan, distance, 0.0)


# --- ground truth in the map frame ----------------------------------------------------------------------


def _sim_info(folder: Path | str | None) -> dict | None:
    if folder is None:
        return None
    folder = Path(folder)
    # A KITTI-layout log may be opened at its root or at sequences/XX: look up to the root.
    candidates = [folder] if folder.suffix == ".json" else [p / "sim.json" for p in (folder, *folder.parents[:3])]
    path = next((c for c in candidates if c.is_file()), None)
    if path is None:
        return None
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: corrupt simulation info ({exc})") from None


def map_source_path(manifest: dict) -> Path | None:
    """The drive log the map was built from, as recorded in the manifest's creation info."""
    created = manifest.get("created", {})
    source = created.get("input_path") or created.get("input") or created.get("log") or created.get("source")
    return None if source is None else Path(source)


def _map_T_world(manifest: dict, map_first_pose: np.ndarray | None) -> np.ndarray | None:
    """The map frame from the world: the map's first input frame, placed by the source log's own GT.

    A map built from ``--frames A:B`` starts at the source log's frame A, not at its origin; the mapping
    pipeline's first pose (``map_first_pose``, identity when unknown) relates that frame to the map frame.
    """
    source = map_source_path(manifest)
    mapped = _sim_info(source)
    if mapped is None or "world_T_origin" not in mapped:
        return None
    world_T_first = np.asarray(mapped["world_T_origin"], float)
    selection = manifest.get("created", {}).get("frame_range")
    if selection and FrameRange.parse(selection).start not in (None, 0):
        from slam.datasets import open_drive_log  # the source log's GT places the map's first frame

        try:
            source_gt = open_drive_log(source).gt_poses
        except (DataError, OSError):
            return None
        if source_gt is None:
            return None
        world_T_first = world_T_first @ source_gt[FrameRange.parse(selection).indices(len(source_gt))[0]]
    first = np.eye(4) if map_first_pose is None else np.asarray(map_first_pose, float)
    return first @ inv(world_T_first)


def ground_truth_in_map_frame(
    log: DriveLog, manifest: dict, map_first_pose: np.ndarray | None = None
) -> np.ndarray | None:
    """The query log's GT (N,4,4) expressed in the map's frame, or None when it cannot be known.

    Simulated logs store GT relative to their own first frame plus ``world_T_origin`` in sim.json; the map's
    frame is its mapping log's first mapped frame: map_T_query = map_T_world @ world_T_origin_query.
    """
    if log.gt_poses is None:
        return None
    query = _sim_info(log.path)
    map_T_world = _map_T_world(manifest, map_first_pose)
    if query is None or map_T_world is None or "world_T_origin" not in query:
        return None
    return map_T_world @ np.asarray(query["world_T_origin"], float) @ np.asarray(log.gt_poses, float)


def keyframe_ground_truth(prior_map) -> np.ndarray | None:
    """The true poses (K,4,4) of the map's keyframes in the map frame (None: unknown, e.g. not simulated)."""
    from slam.datasets import open_drive_log

    source = map_source_path(prior_map.manifest)
    map_T_world = _map_T_world(prior_map.manifest, _first_pose(prior_map))
    if source is None or map_T_world is None:
        return None
    try:
        source_log = open_drive_log(source)
    except (DataError, OSError):
        return None
    if source_log.gt_poses is None:
        return None
    selection = FrameRange.parse(prior_map.manifest.get("created", {}).get("frame_range"))
    frames = selection.indices(len(source_log.gt_poses))[np.asarray(prior_map.keyframe_frames, int)]
    world_T_origin = np.asarray(_sim_info(source)["world_T_origin"], float)
    return map_T_world @ world_T_origin @ source_log.gt_poses[frames]


def map_consistent_ground_truth(gt: np.ndarray, keyframe_poses: np.ndarray, keyframe_gt: np.ndarray) -> np.ndarray:
    """GT re-expressed through the nearest map keyframe: map_pose_k @ inv(true_pose_k) @ gt.

    A SLAM map carries its own drift (decimetres to metres over kilometres), so the pose a perfect localizer
    finds in it differs from the global GT by the map's local error. Relative to the nearest keyframe the
    truth is exact; this is the reference for tracking accuracy in a drifted map.
    """
    _, nearest = cKDTree(keyframe_gt[:, :3, 3]).query(gt[:, :3, 3])
    return keyframe_poses[nearest] @ inv(keyframe_gt[nearest]) @ gt


# --- the pipeline ---------------------------------------------------------------------------------------


def submap_source(prior_map) -> SubmapSource | None:
    """The map's keyframe submaps and their normals as ICP targets (None: a map held in memory without submaps)."""
    try:
        prior_map.submap(0)
    except (TypeError, AttributeError):
        return None
    return lambda i: (prior_map.submap(i), prior_map.submap_normals(i))


def _first_pose(prior_map) -> np.ndarray | None:
    """The map's pose of its first input frame (None: a map without per-frame poses, e.g. built in memory)."""
    try:
        return prior_map.frame_poses[0]
    except (OSError, DataError, IndexError):
        return None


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
    gt_poses: np.ndarray | None = None
    map_consistent_gt_poses: np.ndarray | None = (
        None  # GT through the nearest keyframe (see map_consistent_ground_truth)
    )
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


class RelocalizationPipeline:
    """``run()``: localize every frame of ``log`` in ``prior_map``, write poses, status and a summary to ``out``."""

    def __init__(
        self,
        log: DriveLog,
        prior_map,
        config: PipelineConfig,
        fingerprinter: Fingerprinter,
        visualizer: Visualizer | None = None,
        out: Path | str | None = None,
        progress: Callable[[int, int], None] | None = None,
    ):
        self.log = log
        self.prior_map = prior_map
        self.config = config
        self.fingerprinter = fingerprinter
        self.visualizer = visualizer or Visualizer()
        self.out = None if out is None else Path(out)
        self.progress = progress
        self._check_compatible()

    def _check_compatible(self) -> None:
        expected = self.prior_map.weights_sha256
        if expected is not None and self.fingerprinter.weights_sha256 != expected:
            raise DataError(
                f"{self.prior_map.path}: map built with fingerprint weights sha256 {expected}, but the fingerprinter "
                f"uses {self.fingerprinter.weights_sha256}; fingerprints are not comparable"
            )
        if len(self.log) == 0:
            raise DataError(f"{self.log.path}: the drive log has no frames")

    def run(self) -> RelocResult:
        with frame_loop_threads():  # the cores go to KISS-ICP and Open3D (see slam.threads)
            return self._run()

    def _run(self) -> RelocResult:
        relocalizer = Relocalizer(
            self.prior_map.keyframe_poses, self.prior_map.fingerprints, self.prior_map.map_cloud, self.config.reloc,
            submap_source(self.prior_map),
        )  # fmt: skip
        odometry = Odometry(self.config.odometry, self.config.data)
        continuity = ScanContinuity(self.config.odometry)
        gt = ground_truth_in_map_frame(self.log, self.prior_map.manifest, _first_pose(self.prior_map))
        self.visualizer.log_map_cloud(self.prior_map.map_cloud)
        self.visualizer.log_keyframes(self.prior_map.keyframe_poses)
        states, indices, stamps, travelled, distance = [], [], [], [], 0.0
        for i, frame in iter_frames(self.log, self.config.data.on_bad_frame):
            pose = odometry.register_frame(frame)
            delta = odometry.last_delta if states else None
            # A jump in the log (kidnapping, a gap): scan matching either leaps or stays put while the scene
            # jumps (most of the scan then lands away from the previous one).
            unmatched = continuity.unmatched(self._continuity_points(odometry), pose)
            jumped = delta is not None and (
                np.linalg.norm(delta[:3, 3]) > self.config.reloc.max_odometry_step
                or unmatched > self.config.odometry.max_unmatched_fraction
            )
            if jumped:
                # Scan matching diverged: start it afresh here. The pose is unknown after it, too: drop
                # tracking and search globally.
                odometry = Odometry(self.config.odometry, self.config.data)
                pose = odometry.register_frame(frame)
                continuity = ScanContinuity(self.config.odometry)
                continuity.unmatched(self._continuity_points(odometry), pose)  # the next frame's reference
                delta = None
                relocalizer.lose()
            distance += 0.0 if delta is None else float(np.linalg.norm(delta[:3, 3]))
            # The deskewed scan: raw points of a moving sensor sit up to one sweep's motion off the stamp pose.
            state = relocalizer.step(odometry.last_scan, self.fingerprinter(frame), delta)
            state = replace(state, status=LOST) if jumped else state
            states.append(state)
            indices.append(i)
            stamps.append(frame.stamp)
            travelled.append(distance)
            self._log_frame(i, frame, state, relocalizer, None if gt is None else gt[i])
            if self.progress is not None:
                self.progress(i + 1, len(self.log))
        if not states:
            raise DataError(f"{self.log.path}: no usable frame to localize")
        result = RelocResult(
            out=self.out,
            frames=np.array(indices),
            statuses=[s.status for s in states],
            poses=np.stack([s.pose for s in states]),
            stamps=np.array(stamps, dtype=float),
            particle_spread=np.array([s.particle_spread for s in states]),
            mode_weight=np.array([s.mode_weight for s in states]),
            fingerprint_distance=np.array([s.fingerprint_distance for s in states]),
            mcl_seconds=np.array([s.mcl_seconds for s in states if s.status == SEARCHING]),
            travelled=np.array(travelled),
            gt_poses=None if gt is None else gt[indices],
        )
        keyframe_gt = None if gt is None else keyframe_ground_truth(self.prior_map)
        if keyframe_gt is not None:
            result.map_consistent_gt_poses = map_consistent_ground_truth(
                result.gt_poses, self.prior_map.keyframe_poses, keyframe_gt
            )
        result.summary = summarize(result, relocalizer.max_fingerprint_distance)
        if self.out is not None:
            self.write(result)
        return result

    def _continuity_points(self, odometry: Odometry) -> np.ndarray:
        """The scan the jump check compares, as the mapping pipeline's odometry health check takes it: KISS-ICP's
        downsampled scan (already made), voxelized at the odometry voxel size."""
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(odometry.last_scan_downsampled))
        return np.asarray(cloud.voxel_down_sample(self.config.odometry.voxel_size).points)

    def _log_frame(self, i: int, frame: Frame, state: FrameState, relocalizer: Relocalizer, gt: np.ndarray | None):
        viz = self.visualizer
        viz.set_frame(i, frame.stamp)
        viz.log_pose("estimate", state.pose)
        viz.log_scalar("reloc/fingerprint_distance", state.fingerprint_distance)
        if state.status == SEARCHING:
            viz.log_particles(relocalizer.filter.particles, relocalizer.filter.weights)
            viz.log_scalar("reloc/particle_spread", state.particle_spread)
            viz.log_scalar("reloc/mode_weight", state.mode_weight)
        if i % max(self.config.viz.scan_every, 1) == 0:
            viz.log_scan(transform_points(state.pose, frame.points), frame.ring)
        if gt is not None:
            viz.log_pose("ground_truth", gt)
            t, r = pose_error(gt, state.pose)
            viz.log_scalar("reloc/error_m", t)
            viz.log_scalar("reloc/error_deg", float(np.degrees(r)))

    def write(self, result: RelocResult) -> None:
        """Everything goes to a temporary folder renamed into place: a failed run loses nothing."""
        out = self.out
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
        try:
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
            summary = {"log": str(self.log.path), "map": str(self.prior_map.path), **result.summary}
            (tmp / "summary.json").write_text(json.dumps(summary, indent=2))
            save_config(self.config, tmp)
            if out.exists():
                shutil.rmtree(out)
            os.replace(tmp, out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
