"""Mapping: scans in, a prior map out.

``Mapper`` is the per-frame core and knows nothing of files or drive logs: ``step(frame) -> pose`` runs
odometry -> keyframe? -> fingerprint -> loop candidates -> verification -> iSAM2 update; ``skip(reason)``
records an input frame that could not be read; ``finish()`` runs the batch optimization and returns the result.
Fingerprints, candidate search and verification only run at keyframes, so the per-frame cost is KISS-ICP's plus
one voxelization of the scan (shared by the submaps and the odometry health check). With
``verification.background`` the candidates are verified by a worker thread while the frame loop goes on
(``slam.loop_closure.LoopCloser``); a loop factor enters the graph at the frame its verdict arrives, and only
``finish()`` waits for the verdicts still out.

``MappingPipeline`` loops over a drive log, feeds the mapper, and writes the prior map folder (``slam.map_io``)
and the visualization. Given a prior map it extends it with the drive (``slam.multisession.ExtendingMapper``).
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from itertools import islice
from pathlib import Path

import numpy as np

from slam.config import PipelineConfig
from slam.datasets.base import DriveLog
from slam.datasets.scans import iter_frames
from slam.geometry import first_point_per_voxel
from slam.keyframes import KeyframeSelector
from slam.loop_closure import LoopCloser, LoopDetector, LoopJob, LoopVerdict
from slam.map_changes import MapChanges, current_map_cloud
from slam.map_io import PriorMap, Session, frame_poses_from_keyframes, save_prior_map, session_info
from slam.map_quality import MapQuality, assess_map
from slam.metrics import absolute_trajectory_error, kitti_drift
from slam.odometry import Odometry, OdometryStart, register_start
from slam.odometry_health import OdometryHealth
from slam.pose_graph import PoseGraph
from slam.sim.truth import first_pose, ground_truth_in_map_frame
from slam.start_repair import reanchored, repaired_start
from slam.threads import frame_loop_threads
from slam.types import DataError, Fingerprinter, Frame, Keyframe, LoopClosure, inv, transform_points
from slam.verification import LoopVerifier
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
    stamps: np.ndarray | None = None  # (N,) one per input frame, NaN for a skipped one
    quality: MapQuality | None = None  # loop and revisit residuals after the final optimization, no ground truth
    changes: MapChanges | None = None  # an extended map: where the drive disagrees with the prior map

    @property
    def loops_proposed(self) -> int:
        return len(self.loops)

    @property
    def loops_accepted(self) -> int:
        return sum(loop.accepted for loop in self.loops)

    @property
    def hz(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("inf")


class Mapper:
    """Odometry, keyframes, loop closures and the pose graph, one frame at a time.

    After each ``step``, ``last_keyframe`` is the keyframe that frame started (None: none) and
    ``last_closures`` the verified loop candidates whose verdicts arrived in it (each closure's
    ``extra["verdict_frame"]`` is that frame's index). ``graph`` holds the current keyframe estimate.
    """

    def __init__(self, config: PipelineConfig, fingerprinter: Fingerprinter, start: OdometryStart | None = None):
        self.config = config
        self.fingerprinter = fingerprinter
        self.odometry = Odometry(config.odometry, config.data, start)
        self.health = OdometryHealth(config.odometry)
        self.selector = KeyframeSelector(config.keyframes)
        self.detector = LoopDetector(config.loops, fingerprinter.suggested_threshold, fingerprinter.rerank)
        self.verifier = LoopVerifier(config.verification)
        self.graph = PoseGraph(config.graph)
        self.loop_closer = LoopCloser(self.verifier, config.loops, config.verification.background)
        self.keyframes: list[Keyframe] = []
        self.keyframe_travel: list[float] = []
        self.loops: list[LoopClosure] = []
        self.odometry_poses: list[np.ndarray] = []
        self.stamps: list[float] = []  # NaN for skipped frames
        self.skipped: list[int] = []
        self.travelled = 0.0
        self.timings: dict[str, float] = defaultdict(float)
        self.last_keyframe: Keyframe | None = None
        self.last_closures: list[LoopClosure] = []
        self.start_scans: dict[int, np.ndarray] = {}  # the first seconds' scans by frame index (start repair)
        self.start_repairs = 0  # start frames that took a re-registered pose
        self._first_stamp: float | None = None
        self._started = time.perf_counter()

    @property
    def frames(self) -> int:
        """Input frames so far, skipped ones included: the next frame's index."""
        return len(self.odometry_poses)

    @contextmanager
    def timed(self, stage: str) -> Iterator[None]:
        """Adds the time spent inside to ``timings[stage]``."""
        started = time.perf_counter()
        yield
        self.timings[stage] += time.perf_counter() - started

    def step(self, frame: Frame) -> np.ndarray:
        """The frame's odometry pose (world_T_sensor; the first frame is at the identity)."""
        index = self.frames
        pose, scan = self._track(frame)
        with self.timed("odometry health"):
            self.health.check(index, frame.stamp, scan, pose, self.odometry.rescue)
        self.last_keyframe = None
        if self.selector.is_keyframe(pose):
            self.last_keyframe = self._new_keyframe(index, frame, pose)
            self._propose_loops(self.last_keyframe)
        self.last_closures = self._add_verdicts(self.loop_closer.verdicts(), index)
        if self.last_keyframe is not None or self.last_closures:
            with self.timed("graph"):
                self.graph.update(loop_added=any(loop.accepted for loop in self.last_closures))
        return pose

    def skip(self, reason: str) -> None:
        """An input frame that could not be read. It repeats the last pose, so that results keep one pose per
        input frame."""
        self.skipped.append(self.frames)
        self.health.skipped(self.frames, reason)
        self.odometry_poses.append(self.odometry_poses[-1] if self.odometry_poses else np.eye(4))
        self.stamps.append(np.nan)
        self.last_keyframe, self.last_closures = None, []

    def finish(self) -> MappingResult:
        """The verdicts still out, then a batch optimization over the whole graph; the keyframes take their
        optimized poses, and a loop the optimization dropped as contradicted by the map is marked rejected."""
        with self.timed("verification wait"):
            verdicts = self.loop_closer.verdicts(wait=True)
        self.close()
        if not self.keyframes:
            raise DataError("no usable frame to map")
        self._add_verdicts(verdicts, self.frames - 1)
        with self.timed("start repair"):
            self._repair_start()
        with self.timed("batch optimization"):
            for keyframe, pose in zip(self.keyframes, self.graph.optimize()):
                keyframe.pose = pose
            self.graph.reject_dropped(self.loops)
        odometry = np.stack(self.odometry_poses)
        keyframe_frames = np.array([kf.frame_index for kf in self.keyframes])
        keyframe_poses = np.stack([kf.pose for kf in self.keyframes])
        poses = frame_poses_from_keyframes(odometry, keyframe_frames, self.graph.odometry_poses, keyframe_poses)
        with self.timed("map quality"):
            quality = self._assess(keyframe_poses, keyframe_frames)
        return MappingResult(
            frames=self.frames,
            keyframes=self.keyframes,
            loops=self.loops,
            odometry_poses=odometry,
            poses=poses,
            skipped_frames=self.skipped,
            seconds=time.perf_counter() - self._started,
            timings=dict(self.timings),
            warnings=self.health.warnings(),
            odometry_rescues=len(self.odometry.rescues),
            stamps=np.array(self.stamps),
            quality=quality,
        )

    def _repair_start(self) -> None:
        """The first seconds' frames registered again against the keyframes after them (``slam.start_repair``):
        the odometry chain and the graph's keyframes take their poses, re-expressed so that the first frame stays."""
        keyframe_frames = [keyframe.frame_index for keyframe in self.keyframes]
        old = np.stack(self.odometry_poses)
        repaired = repaired_start(
            self.start_scans, np.array(self.stamps), old, self.keyframes, old[keyframe_frames],
            self.config.start_repair,
        )  # fmt: skip
        if not repaired:
            return
        odometry, correction = reanchored(old, repaired, min(self.start_scans))
        # Each keyframe starts from its current estimate, moved as its odometry pose moved.
        estimate = self.graph.poses()
        initial = correction @ estimate @ inv(old[keyframe_frames]) @ inv(correction) @ odometry[keyframe_frames]
        self.graph.replace_odometry(odometry[keyframe_frames], initial)
        self.odometry_poses = list(odometry)
        for keyframe, pose in zip(self.keyframes, odometry[keyframe_frames]):
            keyframe.pose = pose.copy()
        self.start_repairs = len(repaired)

    def _assess(self, keyframe_poses: np.ndarray, keyframe_frames: np.ndarray) -> MapQuality | None:
        """The map's quality without ground truth, from the optimized keyframes."""
        return assess_map(
            keyframe_poses, [kf.submap for kf in self.keyframes], [kf.normals for kf in self.keyframes],
            self.loops, keyframe_frames, self.config.quality,
        )  # fmt: skip

    def close(self) -> None:
        """Stop the verification worker (``finish`` does; for a run abandoned before it)."""
        self.loop_closer.close()

    # --- steps -------------------------------------------------------------------------------------------

    def _track(self, frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        """The frame's odometry pose and its deskewed scan voxelized at the submap voxel size."""
        with self.timed("odometry"):
            pose = self.odometry.register_frame(frame)
        if self.odometry_poses:
            self.travelled += float(np.linalg.norm(pose[:3, 3] - self.odometry_poses[-1][:3, 3]))
        self.odometry_poses.append(pose)
        self.stamps.append(frame.stamp)
        if self._first_stamp is None:
            self._first_stamp = frame.stamp
        seconds = self.config.start_repair.seconds
        keep_scan = seconds > 0 and frame.stamp - self._first_stamp <= seconds
        with self.timed("submaps"):
            # Voxelized once, uncropped: the submaps crop it, the health check uses all of it. At the default
            # voxel sizes KISS-ICP has voxelized it already, for its own map.
            voxel = self.config.keyframes.submap_voxel
            if np.isclose(voxel, self.odometry.downsample_voxel):
                scan = self.odometry.last_scan_downsampled
            else:
                scan = first_point_per_voxel(self.odometry.last_scan, voxel)
            self.selector.add_scan(pose, scan, self.odometry.deskew_error_deg)
            for number, submap, deskew_error in self.selector.completed:
                keyframe = self.keyframes[number]
                keyframe.submap, keyframe.normals = submap, self.verifier.normals(submap).astype(np.float16)
                keyframe.deskew_error_deg = deskew_error
        if keep_scan:
            self.start_scans[len(self.odometry_poses) - 1] = scan
        return pose, scan

    def _new_keyframe(self, index: int, frame: Frame, pose: np.ndarray) -> Keyframe:
        with self.timed("submaps"):
            submap, deskew_error = self.selector.take_keyframe(pose)
            # Once per keyframe, into the map: verification and relocalization tracking would otherwise each
            # estimate them again (~30 ms of CPU per submap), tracking on nearly every frame.
            normals = self.verifier.normals(submap).astype(np.float16)  # as the map stores them: half the memory
        with self.timed("fingerprints"):
            fingerprint = np.asarray(self.fingerprinter(frame), dtype=np.float32)
        keyframe = Keyframe(
            len(self.keyframes), index, frame.stamp, pose.copy(), fingerprint, submap, normals, deskew_error
        )
        self.keyframes.append(keyframe)
        self.keyframe_travel.append(self.travelled)
        with self.timed("graph"):
            self.graph.add_keyframe(pose)
        return keyframe

    def _propose_loops(self, keyframe: Keyframe) -> None:
        """Hand the keyframe's nearest ``max_verifications`` candidates to the loop closer."""
        with self.timed("loop search"):
            candidates = self.detector.add(keyframe.fingerprint, self.travelled)
        if not candidates:
            return
        job = []
        for candidate in candidates[: self.config.loops.max_verifications]:
            match = self.keyframes[candidate.match]
            # The graph's current estimate already holds earlier loops: only drift since then should remain.
            predicted = inv(self.graph.pose(match.id)) @ self.graph.pose(keyframe.id)
            job.append((candidate, match, predicted, self.travelled - self.keyframe_travel[match.id]))
        self.loop_closer.submit(LoopJob(keyframe, job))

    def _add_verdicts(self, verdicts: list[LoopVerdict], index: int) -> list[LoopClosure]:
        """Record the verified candidates; each accepted one becomes a loop factor (for the next graph update)."""
        closures = []
        for verdict in verdicts:
            self.timings["verification"] += verdict.seconds
            for closure in verdict.closures:
                closure.extra["verdict_frame"] = index
                if closure.accepted:
                    self.graph.add_loop(closure.query, closure.match, closure.match_T_query)
            closures += verdict.closures
        self.loops.extend(closures)
        return closures


def log_start(log: DriveLog, config: PipelineConfig) -> OdometryStart | None:
    """How the drive starts, from its first ``odometry.start_map_frames`` or else ``start_frames`` frames
    (``register_start``): the ``start`` of the odometry that maps it."""
    count = config.odometry.start_map_frames or config.odometry.start_frames
    if count == 0:
        return None
    ignore = lambda index, error: None  # noqa: E731  the frame loop reports bad frames
    frames = iter_frames(log, config.data.on_bad_frame, on_skip=ignore)
    return register_start((frame for _, frame in islice(frames, count)), config.odometry, config.data)


class MappingPipeline:
    def __init__(
        self,
        log: DriveLog,
        config: PipelineConfig,
        fingerprinter: Fingerprinter,
        visualizer: Visualizer | None = None,
        out: Path | None = None,
        overwrite: bool = False,
        creation: dict | None = None,
        on_frame: Callable[[int], None] | None = None,
        prior: PriorMap | None = None,
    ):
        """``out``: where the prior map goes (None: not saved); ``creation``: extra manifest info;
        ``on_frame(index)``: called after each frame (progress bars); ``prior``: a map the drive extends (the
        result's poses are then in its frame, and ``out`` gets every session)."""
        self.log = log
        self.config = config
        self.fingerprinter = fingerprinter
        self.viz = visualizer or Visualizer()
        self.out = out
        self.overwrite = overwrite
        self.creation = creation or {}
        self.on_frame = on_frame or (lambda index: None)
        self.prior = prior
        self.mapper: Mapper | None = None  # the core of the current run

    def run(self) -> MappingResult:
        # One scan per keyframe is a tiny network input: a second torch thread only adds OpenMP spin-waits,
        # which on a busy 2-core machine turned ~2 ms inferences into ~150 ms ones (see slam.threads).
        with frame_loop_threads():
            return self._run()

    def _run(self) -> MappingResult:
        start = log_start(self.log, self.config)
        if self.prior is None:
            mapper = self.mapper = Mapper(self.config, self.fingerprinter, start)
        else:
            from slam.multisession import ExtendingMapper  # it builds on this module

            mapper = self.mapper = ExtendingMapper(self.config, self.fingerprinter, self.prior, start)
        if self.log.gt_poses is not None and self.prior is None:
            self.viz.log_trajectory("slam/ground_truth", inv(self.log.gt_poses[0]) @ self.log.gt_poses)
        skip = lambda index, error: mapper.skip(str(error))  # noqa: E731
        try:
            for index, frame in iter_frames(self.log, self.config.data.on_bad_frame, on_skip=skip):
                pose = mapper.step(frame)
                if mapper.last_keyframe is not None or mapper.last_closures:
                    self._log_keyframe(mapper.last_closures)
                self._log_frame(index, frame, pose)
                self.on_frame(index)
            try:
                result = mapper.finish()
            except DataError as exc:
                raise DataError(f"{self.log.path}: {exc}") from None
        finally:
            mapper.close()  # the worker of a run that failed
        result.metrics = self._metrics(result.odometry_poses, result.poses)
        if self.prior is None:  # an extending run's poses are in the prior map's frame
            self.viz.log_trajectory("slam/optimized", result.poses)
        if self.out is not None:
            with mapper.timed("save map"):
                result.map_path = self._save(result)
        result.timings = dict(mapper.timings)
        return result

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
        if self.prior is not None:
            map_gt = ground_truth_in_map_frame(self.log, self.prior.manifest, first_pose(self.prior))
            if map_gt is not None:  # the truth in the map frame: no alignment
                metrics["ate_map_frame_m"] = absolute_trajectory_error(map_gt, optimized, align=False).rmse
        return metrics

    def creation_info(self, result: MappingResult) -> dict:
        """The run's creation info for the map's manifest (``slam.map_io.session_info`` takes its session entry)."""
        return {
            "input_path": str(self.log.path),
            "input_format": self.log.format,
            "skipped_frames": result.skipped_frames,
            "warnings": result.warnings,
            "seconds": round(result.seconds, 3),
            **self.creation,
        }

    def _save(self, result: MappingResult) -> Path:
        creation = self.creation_info(result)
        joined = None if self.prior is None else self.mapper.joined  # an extended map: every session
        sessions = None
        if joined is not None:
            sessions = joined.sessions[:-1] + [Session(session_info(creation), result.poses, result.stamps)]
        cloud, dropped = current_map_cloud(
            np.stack([kf.pose for kf in result.keyframes]), [kf.submap for kf in result.keyframes],
            np.zeros(len(result.keyframes), np.int64) if joined is None else joined.keyframe_sessions,
            result.changes, self.config.map.map_voxel,
        )  # fmt: skip
        return save_prior_map(
            self.out,
            keyframes=result.keyframes,
            graph=self.mapper.graph,
            frame_poses=result.poses,
            frame_stamps=result.stamps,
            sessions=sessions,
            keyframe_sessions=None if joined is None else joined.keyframe_sessions,
            loops=result.loops,
            config=self.config,
            fingerprint_method=self.fingerprinter.method,
            weights_sha256=self.fingerprinter.weights_sha256,
            map_cloud=cloud,
            creation=creation,
            quality=result.quality.summary(),
            changes=None if result.changes is None else result.changes.summary(dropped),
            overwrite=self.overwrite,
        )

    # --- visualization -----------------------------------------------------------------------------------

    def _log_frame(self, index: int, frame: Frame, pose: np.ndarray) -> None:
        with self.mapper.timed("viz"):
            self.viz.set_frame(index, frame.stamp)
            self.viz.log_pose("slam/lidar", pose)
            if index % self.config.viz.scan_every == 0:
                self.viz.log_scan(transform_points(pose, frame.points), frame.ring)

    def _log_keyframe(self, closures: list[LoopClosure]) -> None:
        mapper = self.mapper
        with mapper.timed("viz"):
            for closure in closures:
                self.viz.log_scalar("loops/fingerprint_distance", closure.fingerprint_distance)
            # Whole trajectories are re-logged only now and then: their size grows with the run.
            if not closures and len(mapper.keyframes) % self.config.viz.scan_every:
                return
            keyframe_poses = mapper.graph.poses()
            self.viz.log_trajectory("slam/odometry", np.stack(mapper.odometry_poses))
            self.viz.log_trajectory("slam/keyframes_optimized", keyframe_poses)
            self.viz.log_keyframes(keyframe_poses)
            if closures:
                positions = keyframe_poses[:, :3, 3]
                query = np.array([positions[c.query] for c in closures])
                match = np.array([positions[c.match] for c in closures])
                self.viz.log_loops(query, match, np.array([c.accepted for c in closures]))
