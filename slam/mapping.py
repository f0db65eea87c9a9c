"""The mapping pipeline: a drive log in, a prior map out.

Per frame: odometry -> keyframe? -> fingerprint -> loop candidates -> verification -> iSAM2 update -> viz.
At the end: batch optimization, then the prior map folder (``slam.map_io``). Fingerprints, candidate
search, verification and graph updates only run at keyframes, so the per-frame cost is KISS-ICP's plus
one voxelization of the scan (shared by the submaps and the odometry health check).
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np

from slam.config import PipelineConfig
from slam.datasets.base import DriveLog
from slam.datasets.scans import iter_frames
from slam.keyframes import KeyframeSelector, voxelize
from slam.loop_closure import LoopDetector
from slam.map_io import build_map_cloud, frame_poses_from_keyframes, save_prior_map
from slam.metrics import absolute_trajectory_error, kitti_drift
from slam.odometry import Odometry
from slam.odometry_health import OdometryHealth
from slam.pose_graph import PoseGraph
from slam.threads import frame_loop_threads
from slam.types import DataError, Frame, Keyframe, LoopClosure, inv, transform_points
from slam.verification import LoopVerifier, PreparedSubmap
from slam.viz import Visualizer


@dataclass
class MappingResult:
    frames: int
    keyframes: list[Keyframe]
    loops: list[LoopClosure]  # every verified candidate, accepted or not
    odometry_poses: np.ndarray  # (N, 4, 4) one per input frame
    poses: np.ndarray  # (N, 4, 4) optimized, one per input frame
    skipped_frames: list[int]
    seconds: float
    timings: dict[str, float]  # seconds per stage, summed over the run
    metrics: dict[str, float] = field(default_factory=dict)  # ATE / drift when the log has ground truth
    warnings: list[str] = field(default_factory=list)  # skipped frames, featureless stretches, dropped frames
    odometry_rescues: int = 0  # frames the odometry registered again from another initial guess
    map_path: Path | None = None

    @property
    def loops_proposed(self) -> int:
        return len(self.loops)

    @property
    def loops_accepted(self) -> int:
        return sum(loop.accepted for loop in self.loops)

    @property
    def hz(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("inf")


class MappingPipeline:
    def __init__(
        self,
        log: DriveLog,
        config: PipelineConfig,
        fingerprinter,
        visualizer: Visualizer | None = None,
        out: Path | None = None,
        overwrite: bool = False,
        creation: dict | None = None,
        on_frame: Callable[[int], None] | None = None,
    ):
        """``out``: where the prior map goes (None: not saved); ``creation``: extra manifest info;
        ``on_frame(index)``: called after each frame (progress bars)."""
        self.log = log
        self.config = config
        self.fingerprinter = fingerprinter
        self.viz = visualizer or Visualizer()
        self.out = out
        self.overwrite = overwrite
        self.creation = creation or {}
        self.on_frame = on_frame or (lambda index: None)

        self.odometry = Odometry(config.odometry, config.data)
        self.health = OdometryHealth(config.odometry)
        self.selector = KeyframeSelector(config.keyframes)
        self.detector = LoopDetector(config.loops, fingerprinter.suggested_threshold)
        self.verifier = LoopVerifier(config.verification)
        self.graph = PoseGraph(config.graph)
        self.keyframes: list[Keyframe] = []
        self.keyframe_travel: list[float] = []
        self.last_loop_keyframe = -(10**9)
        self.loops: list[LoopClosure] = []
        self.odometry_poses: list[np.ndarray] = []
        self.stamps: list[float] = []  # NaN for skipped frames
        self.skipped: list[int] = []
        self.travelled = 0.0
        self.timings: dict[str, float] = defaultdict(float)

    @contextmanager
    def _timed(self, stage: str):
        started = time.perf_counter()
        yield
        self.timings[stage] += time.perf_counter() - started

    def run(self) -> MappingResult:
        # One scan per keyframe is a tiny network input: a second torch thread only adds OpenMP spin-waits,
        # which on a busy 2-core machine turned ~2 ms inferences into ~150 ms ones (see slam.threads).
        with frame_loop_threads():
            return self._run()

    def _run(self) -> MappingResult:
        started = time.perf_counter()
        if self.log.gt_poses is not None:
            self.viz.log_trajectory("slam/ground_truth", inv(self.log.gt_poses[0]) @ self.log.gt_poses)
        for index, frame in iter_frames(self.log, self.config.data.on_bad_frame, on_skip=self._skip):
            pose, scan = self._track(frame)
            with self._timed("odometry health"):
                self.health.check(index, frame.stamp, scan, pose, self.odometry.rescue)
            if self.selector.is_keyframe(pose):
                keyframe = self._new_keyframe(index, frame, pose)
                closures = self._close_loops(keyframe)
                with self._timed("graph"):
                    self.graph.update(loop_added=any(loop.accepted for loop in closures))
                self._log_keyframe(closures)
            self._log_frame(index, frame, pose)
            self.on_frame(index)
        if not self.keyframes:
            raise DataError(f"{self.log.path}: no usable frame to map")
        with self._timed("batch optimization"):
            self._apply_optimized(self.graph.optimize())
        odometry_poses, poses = self._frame_poses()
        seconds = time.perf_counter() - started
        result = MappingResult(
            frames=len(self.log),
            keyframes=self.keyframes,
            loops=self.loops,
            odometry_poses=odometry_poses,
            poses=poses,
            skipped_frames=self.skipped,
            seconds=seconds,
            timings=dict(self.timings),
            metrics=self._metrics(odometry_poses, poses),
            warnings=self.health.warnings(),
            odometry_rescues=len(self.odometry.rescues),
        )
        self.viz.log_trajectory("slam/optimized", poses)
        if self.out is not None:
            with self._timed("save map"):
                result.map_path = self._save(result)
            result.timings = dict(self.timings)
        return result

    # --- steps -------------------------------------------------------------------------------------------

    def _skip(self, index: int, error: DataError) -> None:
        self.skipped.append(index)
        self.health.skipped(index, str(error))
        # Skipped frames repeat the last pose so that trajectory files keep one line per input frame.
        self.odometry_poses.append(self.odometry_poses[-1] if self.odometry_poses else np.eye(4))
        self.stamps.append(np.nan)

    def _track(self, frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        """The frame's odometry pose and its deskewed scan voxelized at the submap voxel size."""
        with self._timed("odometry"):
            pose = self.odometry.register_frame(frame)
        if self.odometry_poses:
            self.travelled += float(np.linalg.norm(pose[:3, 3] - self.odometry_poses[-1][:3, 3]))
        self.odometry_poses.append(pose)
        self.stamps.append(frame.stamp)
        with self._timed("submaps"):
            # Voxelized once, uncropped: the submaps crop it, the health check uses all of it. At the default
            # voxel sizes KISS-ICP has voxelized it already, for its own map.
            voxel = self.config.keyframes.submap_voxel
            if np.isclose(voxel, self.odometry.downsample_voxel):
                scan = self.odometry.last_scan_downsampled
            else:
                scan = voxelize(self.odometry.last_scan, voxel)
            self.selector.add_scan(pose, scan)
        return pose, scan

    def _new_keyframe(self, index: int, frame: Frame, pose: np.ndarray) -> Keyframe:
        with self._timed("submaps"):
            submap = self.selector.take_keyframe(pose)
            # Once per keyframe, into the map: verification and relocalization tracking would otherwise each
            # estimate them again (~30 ms of CPU per submap), tracking on nearly every frame.
            normals = self.verifier.normals(submap).astype(np.float16)  # as the map stores them: half the memory
        with self._timed("fingerprints"):
            fingerprint = np.asarray(self.fingerprinter(frame), dtype=np.float32)
        keyframe = Keyframe(len(self.keyframes), index, frame.stamp, pose.copy(), fingerprint, submap, normals)
        self.keyframes.append(keyframe)
        self.keyframe_travel.append(self.travelled)
        with self._timed("graph"):
            self.graph.add_keyframe(pose)
        return keyframe

    def _close_loops(self, keyframe: Keyframe) -> list[LoopClosure]:
        """Verify up to ``max_verifications`` candidates nearest first; the first accepted one becomes a
        loop factor. Right after a loop, the next keyframes add little: searching resumes after
        ``min_loop_interval`` keyframes (verification is the costly stage)."""
        with self._timed("loop search"):
            candidates = self.detector.add(keyframe.fingerprint, self.travelled)
        if keyframe.id - self.last_loop_keyframe < self.config.loops.min_loop_interval:
            return []
        closures = []
        prepared: dict[int, PreparedSubmap] = {}  # the query's normals etc. serve all of its candidates

        def prepared_submap(keyframe_id: int) -> PreparedSubmap:  # verify calls it only past the odometry gate
            if keyframe_id not in prepared:
                owner = self.keyframes[keyframe_id]
                prepared[keyframe_id] = self.verifier.prepare(owner.submap, owner.normals)
            return prepared[keyframe_id]

        for candidate in candidates[: self.config.loops.max_verifications]:
            match = self.keyframes[candidate.match]
            # The graph's current estimate already holds earlier loops: only drift since then should remain.
            predicted = inv(self.graph.pose(match.id)) @ self.graph.pose(keyframe.id)
            travelled = self.travelled - self.keyframe_travel[match.id]
            with self._timed("verification"):
                closure = self.verifier.verify(
                    candidate,
                    partial(prepared_submap, keyframe.id),
                    partial(prepared_submap, match.id),
                    predicted,
                    travelled,
                )
            closures.append(closure)
            if closure.accepted:
                self.graph.add_loop(closure.query, closure.match, closure.match_T_query)
                self.last_loop_keyframe = keyframe.id
                break
        self.loops.extend(closures)
        return closures

    def _apply_optimized(self, poses: np.ndarray) -> None:
        for keyframe, pose in zip(self.keyframes, poses):
            keyframe.pose = pose

    def _frame_poses(self) -> tuple[np.ndarray, np.ndarray]:
        odometry = np.stack(self.odometry_poses)
        keyframe_frames = np.array([kf.frame_index for kf in self.keyframes])
        optimized = frame_poses_from_keyframes(
            odometry, keyframe_frames, self.graph.odometry_poses, np.stack([kf.pose for kf in self.keyframes])
        )
        return odometry, optimized

    def _metrics(self, odometry: np.ndarray, optimized: np.ndarray) -> dict[str, float]:
        gt = self.log.gt_poses
        if gt is None:
            return {}
        gt = inv(gt[0]) @ gt  # both start at the identity
        metrics = {
            "ate_odometry_m": absolute_trajectory_error(gt, odometry).rmse,
            "ate_m": absolute_trajectory_error(gt, optimized).rmse,
        }
        for name, poses in (("odometry", odometry), ("slam", optimized)):
            drift = kitti_drift(gt, poses)
            if drift is not None:
                metrics[f"drift_{name}_percent"] = drift.translation_percent
        return metrics

    def _save(self, result: MappingResult) -> Path:
        return save_prior_map(
            self.out,
            keyframes=self.keyframes,
            graph=self.graph,
            frame_poses=result.poses,
            frame_stamps=np.array(self.stamps),
            loops=self.loops,
            config=self.config,
            fingerprint_method=self.fingerprinter.method,
            weights_sha256=self.fingerprinter.weights_sha256,
            map_cloud=build_map_cloud(
                np.stack([kf.pose for kf in self.keyframes]),
                [kf.submap for kf in self.keyframes],
                self.config.map.map_voxel,
            ),
            creation={
                "input_path": str(self.log.path),
                "input_format": self.log.format,
                "skipped_frames": self.skipped,
                "warnings": result.warnings,
                "seconds": round(result.seconds, 3),
                **self.creation,
            },
            overwrite=self.overwrite,
        )

    # --- visualization -----------------------------------------------------------------------------------

    def _log_frame(self, index: int, frame: Frame, pose: np.ndarray) -> None:
        with self._timed("viz"):
            self.viz.set_frame(index, frame.stamp)
            self.viz.log_pose("slam/lidar", pose)
            if index % self.config.viz.scan_every == 0:
                self.viz.log_scan(transform_points(pose, frame.points), frame.ring)

    def _log_keyframe(self, closures: list[LoopClosure]) -> None:
        with self._timed("viz"):
            for closure in closures:
                self.viz.log_scalar("loops/fingerprint_distance", closure.fingerprint_distance)
            # Whole trajectories are re-logged only now and then: their size grows with the run.
            if not closures and len(self.keyframes) % self.config.viz.scan_every:
                return
            keyframe_poses = self.graph.poses()
            self.viz.log_trajectory("slam/odometry", np.stack(self.odometry_poses))
            self.viz.log_trajectory("slam/keyframes_optimized", keyframe_poses)
            self.viz.log_keyframes(keyframe_poses)
            if closures:
                positions = keyframe_poses[:, :3, 3]
                query = np.array([positions[c.query] for c in closures])
                match = np.array([positions[c.match] for c in closures])
                self.viz.log_loops(query, match, np.array([c.accepted for c in closures]))
