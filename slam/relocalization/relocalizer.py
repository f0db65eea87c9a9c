"""The relocalization state machine: global localization (MCL on fingerprint matches, ICP refinement) then
tracking against a prior map given as plain arrays; it knows nothing of files.

Status per frame:
  searching  MCL has not converged (or ICP refused its pose); the pose is the mean of the particles' dominant mode
  converged  the frame MCL converged and ICP against the map accepted the refined pose
  tracking   odometry prediction corrected by ICP against the local map
  lost       tracking failed ``failures_to_lost`` frames in a row; MCL spreads globally again
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from locnet.index import FingerprintIndex, Rerank
from slam.config import RelocConfig
from slam.relocalization.mcl import ParticleFilter
from slam.relocalization.tracking import MapRegistration, PoseTracker, SubmapSource
from slam.types import se2_to_se3, yaw_of

SEARCHING, CONVERGED, TRACKING, LOST = "searching", "converged", "tracking", "lost"


@dataclass(frozen=True)
class FrameState:
    status: str
    pose: np.ndarray  # best estimate, world_T_sensor in the map frame
    particle_spread: float  # of the particles' dominant mode, metres (nan while tracking: the particles are not used)
    fingerprint_distance: float  # to the nearest map fingerprint
    mcl_seconds: float  # time of the MCL update this frame (0 while tracking)
    mode_weight: float = np.nan  # the dominant mode's share of the particle weight (nan while tracking)


# The gate's percentile is taken over at most this many map fingerprints (a seeded sample in larger maps):
# a percentile needs no more, and querying every fingerprint of a fleet's map would dominate loading it.
GATE_SAMPLE = 10_000


def plausible_fingerprint_distance(
    fingerprints: np.ndarray, config: RelocConfig, index: FingerprintIndex | None = None
) -> float:
    """Matches farther than this are not observations: out of the mapped area, or a changed scene.

    Default: ``fingerprint_gate_factor`` x the 95th percentile of each map fingerprint's distance to its
    nearest other map fingerprint (the spread of same-place matches within the map). ``index``: the map's
    index over ``fingerprints`` (built here when None).
    """
    if config.max_fingerprint_distance is not None:
        return config.max_fingerprint_distance
    if len(fingerprints) < 2:
        return np.inf
    index = FingerprintIndex(fingerprints) if index is None else index
    sample = fingerprints
    if len(fingerprints) > GATE_SAMPLE:
        sample = fingerprints[np.random.default_rng(0).choice(len(fingerprints), GATE_SAMPLE, replace=False)]
    distances, _ = index.query(sample, k=2)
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
        rerank: Rerank | None = None,
    ):
        """``submap(i)``: keyframe i's local cloud in its own frame and its normals (the ICP target); None: the map
        cloud. ``rerank``: the fingerprinter's, how the map's fingerprints are ranked (None: Euclidean)."""
        self.config = config
        self.keyframe_poses = np.asarray(keyframe_poses, dtype=float)
        fingerprints = np.asarray(fingerprints, dtype=np.float32)
        self.fingerprint_index = FingerprintIndex(fingerprints, config.index_backend, rerank=rerank)
        self.max_fingerprint_distance = plausible_fingerprint_distance(fingerprints, config, self.fingerprint_index)
        self._keyframe_xy = cKDTree(self.keyframe_poses[:, :2, 3])
        self.filter = ParticleFilter(config, self.keyframe_poses[:, :2, 3])
        self.registration = MapRegistration(map_cloud, config, self.keyframe_poses, submap)
        self.tracker: PoseTracker | None = None

    def match(self, fingerprint: np.ndarray) -> tuple[np.ndarray | None, float]:
        """Top-k map keyframe positions within the plausible distance (None: no observation), best distance."""
        distances, indices = self.fingerprint_index.query(fingerprint, k=self.config.top_k)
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
