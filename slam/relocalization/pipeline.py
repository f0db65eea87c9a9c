"""Relocalization of a drive log in a prior map (paper Sec. III-C).

``RelocalizationPipeline`` reads the log, runs odometry and the fingerprinter, feeds the state machine
(``slam.relocalization.relocalizer``) and writes the results (``slam.relocalization.results``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from slam.config import PipelineConfig
from slam.datasets.base import DriveLog
from slam.datasets.scans import iter_frames
from slam.geometry import voxel_centroids
from slam.odometry import Odometry
from slam.odometry_health import ScanContinuity
from slam.relocalization.relocalizer import LOST, SEARCHING, FrameState, Relocalizer
from slam.relocalization.results import RelocResult, summarize, write_results
from slam.relocalization.tracking import SubmapSource
from slam.sim.truth import (
    best_fit_alignment,
    first_pose,
    ground_truth_in_map_frame,
    keyframe_ground_truth,
    map_consistent_ground_truth,
)
from slam.threads import frame_loop_threads
from slam.types import DataError, Fingerprinter, Frame, pose_error, transform_points
from slam.viz import Visualizer


def submap_source(prior_map) -> SubmapSource | None:
    """The map's keyframe submaps and their normals as ICP targets (None: a map held in memory without submaps)."""
    try:
        prior_map.submap(0)
    except (TypeError, AttributeError):
        return None
    return lambda i: (prior_map.submap(i), prior_map.submap_normals(i))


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
        built_with = self.prior_map.fingerprint_method
        if built_with != self.fingerprinter.method:
            raise DataError(
                f"{self.prior_map.path}: map built with {built_with} fingerprints, but the fingerprinter is "
                f"{self.fingerprinter.method}; fingerprints are not comparable"
            )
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
            submap_source(self.prior_map), self.fingerprinter.rerank,
        )  # fmt: skip
        odometry = Odometry(self.config.odometry, self.config.data)
        continuity = ScanContinuity(self.config.odometry)
        map_first_pose = first_pose(self.prior_map)
        gt = ground_truth_in_map_frame(self.log, self.prior_map.manifest, map_first_pose)
        # The truth as the map's ATE places it (best fit); anchored at the map's first frame where that is unknown.
        map_T_truth = None if gt is None else best_fit_alignment(self.prior_map, map_first_pose)
        if map_T_truth is not None:
            gt = map_T_truth @ gt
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
        keyframe_gt = None if gt is None else keyframe_ground_truth(self.prior_map, map_first_pose)
        if keyframe_gt is not None:
            if map_T_truth is not None:
                keyframe_gt = map_T_truth @ keyframe_gt
            result.map_consistent_gt_poses = map_consistent_ground_truth(
                result.gt_poses, self.prior_map.keyframe_poses, keyframe_gt
            )
        result.summary = summarize(result, relocalizer.max_fingerprint_distance)
        if self.out is not None:
            write_results(self.out, result, self.config, self.log.path, self.prior_map.path)
        return result

    def _continuity_points(self, odometry: Odometry) -> np.ndarray:
        """The scan the jump check compares, as the mapping pipeline's odometry health check takes it: KISS-ICP's
        downsampled scan (already made), voxelized at the odometry voxel size."""
        return np.asarray(voxel_centroids(odometry.last_scan_downsampled, self.config.odometry.voxel_size).points)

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
