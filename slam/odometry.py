"""LiDAR odometry with the kiss-icp library: a stateful core that knows nothing of files.

Poses and deskewed scans refer to the frame's *stamp* (per-point ``times`` are relative to it), the
instant ground truth and every other stage use. KISS-ICP's own deskew cannot give that: it normalises
the per-point times to [0, 1] over the sweep, spreads the whole motion since the previous frame over
them and expresses the scan (and so the pose) at the sweep's *last* point. With a 10 Hz sensor that
puts poses ~0.1 s of motion (1 m at 10 m/s) after their stamp, and on a thinned log (``--frames ::2``)
it also over-deskews by the thinning factor. Both made loop closures between submaps disagree with
ground truth by 0.4-3 m / 2-17 deg on revisits in the other direction.

So the scan is deskewed here with KISS-ICP's constant-velocity model, scaled by the real time between
frames, to the *middle* of its sweep; KISS-ICP registers that scan, and its pose (and the scan) are then
moved back to the stamp. Mid-sweep, because the velocity used to deskew comes from the previous poses:
a velocity error then only bends the scan, whereas deskewing to the sweep start also shifts the whole
scan by half the error, which shifts the next pose, the next velocity, and so on. At 10 Hz that loop
oscillated with growing amplitude (0.5 m / 1.5 m steps for 1 m, diverging within 40 frames).

KISS-ICP registers each scan from one initial guess, the constant-velocity one. At a low frame rate (a thinned or
5 Hz log, dropped frames) the turn rate changes a lot between frames at corner entries and exits, the guess
misses by several degrees and ICP can stop in a wrong minimum, which then sits in its local map for good.
``RegistrationRescue`` checks each result against the previous scan and, when it fits poorly, retries from
other guesses and keeps the one that fits KISS-ICP's local map best (see there). Until a frame has fitted well, the
guesses include driving forwards at a few speeds: a log that starts while driving at a low rate (2.5 Hz at 11.5 m/s:
4.6 m between frames) puts its second frame beyond the reach of a registration from standing still, and KISS-ICP
would then stay put for good, each next frame again guessed at no motion.

The constant velocity also deskews badly where the turn rate changes fast (corner entries and exits): at 5 Hz a
town corner's sweep turns up to 18 deg, several degrees unlike the last frame's. After a frame whose registration
turned far from the constant-velocity guess, the next frame is registered once beforehand against the local map
(which that registration only reads) and deskewed with the motion it finds; KISS-ICP then registers that scan,
starting where the first registration ended.

KISS-ICP also starts from standing still and from an empty local map. A drive that starts in motion has its first
sweeps left undeskewed and its first registrations guessed at no motion; and while the local map holds only a few
scans, their ground rings, which move with the sensor, pull each registration towards no motion. The odometry
keeps the resulting offset between the first frames and the rest for good: decimetres at city speed, and 3.6 m
over the first 20 frames of the simulated training town at KITTI 00's frame 2240, where the drive moves forwards at
2.4 m/s and KISS-ICP ran backwards. ``register_start`` registers the first frames once beforehand; ``Odometry``
then starts with the motion they end with. With ``odometry.start_map_frames`` it also registers the first half of
them again, backwards, against the local map of the second half (registered after that start-up), and
``Odometry`` starts from that map and the motion it gives the first frame (off by default: see the config).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass

import numba
import numpy as np
from kiss_icp.config import KISSConfig
from kiss_icp.kiss_icp import KissICP
from kiss_icp.mapping import VoxelHashMap
from kiss_icp.registration import Registration
from kiss_icp.threshold import get_threshold_estimator
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from slam.config import DataConfig, OdometryConfig
from slam.odometry_health import ScanContinuity
from slam.types import Frame, inv, pose_error, transform_points

logger = logging.getLogger("slam.odometry")


def kiss_config(odometry: OdometryConfig, data: DataConfig) -> KISSConfig:
    config = KISSConfig()
    config.data.max_range = data.max_range
    config.data.min_range = data.min_range
    config.data.deskew = False  # done by deskew_scan (see the module docstring)
    config.mapping.voxel_size = odometry.voxel_size if odometry.voxel_size is not None else data.max_range / 100.0
    config.mapping.max_points_per_voxel = odometry.max_points_per_voxel
    config.adaptive_threshold.initial_threshold = odometry.initial_threshold
    config.adaptive_threshold.min_motion_th = odometry.min_motion_th
    config.registration.max_num_threads = odometry.max_threads
    return config


def scaled_motion(motion: np.ndarray, fraction: float) -> np.ndarray:
    """The constant-velocity share ``fraction`` of ``motion`` (4x4): rotation vector and translation scaled."""
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(fraction * Rotation.from_matrix(motion[:3, :3]).as_rotvec()).as_matrix()
    out[:3, 3] = fraction * motion[:3, 3]
    return out


def deskew_scan(
    points: np.ndarray, times: np.ndarray, motion: np.ndarray, seconds: float, reference: float = 0.0
) -> np.ndarray:
    """Points fired ``times`` seconds after the stamp, moved into the sensor frame at ``reference`` seconds
    after the stamp (0: the stamp itself).

    ``motion``: the sensor's motion (4x4, previous frame -> its successor) over ``seconds``; a point at time
    t sees the fraction (t - reference) / seconds of it (the constant-velocity model, ``scaled_motion``)."""
    fraction = (np.asarray(times, dtype=float) - reference) / seconds
    rotvec = Rotation.from_matrix(motion[:3, :3]).as_rotvec()
    angle = float(np.linalg.norm(rotvec))
    if angle <= 1e-12:
        return points + fraction[:, None] * motion[:3, 3]
    z = rotvec / angle
    x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    axes = np.stack([x, np.cross(z, x), z])  # rows: the axis frame's unit vectors
    return _turn_about_axis(np.ascontiguousarray(points, dtype=np.float64), fraction, axes, angle, axes @ motion[:3, 3])


@numba.njit(cache=True)
def _turn_about_axis(
    points: np.ndarray, fraction: np.ndarray, axes: np.ndarray, angle: float, shift: np.ndarray
) -> np.ndarray:
    """Each point turned by ``fraction * angle`` about ``axes``' z and moved by ``fraction * shift`` (both in the
    axis frame, whose unit vectors are ``axes``' rows): every point turns about the same axis, so in that frame
    the turn is a 2D rotation of x, y. One compiled pass: 128k points in 2.9 ms, against 13.6 ms for the same
    arithmetic as NumPy array operations (one BLAS thread, as the frame loop runs)."""
    out = np.empty_like(points)
    for i in range(points.shape[0]):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        u = axes[0, 0] * x + axes[0, 1] * y + axes[0, 2] * z
        v = axes[1, 0] * x + axes[1, 1] * y + axes[1, 2] * z
        w = axes[2, 0] * x + axes[2, 1] * y + axes[2, 2] * z
        cos, sin = np.cos(fraction[i] * angle), np.sin(fraction[i] * angle)
        a = u * cos - v * sin + shift[0] * fraction[i]
        b = u * sin + v * cos + shift[1] * fraction[i]
        c = w + shift[2] * fraction[i]
        out[i, 0] = a * axes[0, 0] + b * axes[1, 0] + c * axes[2, 0]
        out[i, 1] = a * axes[0, 1] + b * axes[1, 1] + c * axes[2, 1]
        out[i, 2] = a * axes[0, 2] + b * axes[1, 2] + c * axes[2, 2]
    return out


@dataclass(frozen=True)
class Rescue:
    """A frame whose constant-velocity registration fit poorly and that another initial guess registered better.
    Fits: the share of the scan farther than ``match_distance`` from KISS-ICP's local map (``MapFit``)."""

    stamp: float
    guess: str  # the initial guess that won: "no motion", "last good velocity", "yaw +5 deg", ...
    unmatched_before: float
    unmatched_after: float


class RegistrationRescue:
    """KISS-ICP's ``Registration`` for ``KissICP.register_frame``, which calls ``align_points_to_map`` once per
    frame with its constant-velocity guess and then updates its adaptive threshold, local map and velocity with
    the pose it gets back. Here that result is checked against the previous scan first (one kd-tree query); when
    too much of the scan lands away from it, and from KISS-ICP's local map too, ICP runs again from ``guesses``
    (set per frame by ``Odometry``) and from yaw steps around the constant-velocity guess, and the one that fits
    the local map best goes back to KISS-ICP. The trials only read the local map, so KISS-ICP's state sees one
    registration per frame, as ever."""

    def __init__(self, registration: Registration, config: OdometryConfig):
        self.registration = registration
        self.config = config
        self.previous = ScanContinuity(config)  # the previous frame's scan, placed by its pose
        self.guesses: dict[str, np.ndarray] = {}  # name -> world pose: this frame's other initial guesses
        self.start: np.ndarray | None = None  # this frame's first initial guess where not the constant-velocity one
        self.unmatched = 0.0  # this frame's fit, as returned
        # this frame's winning guess, and the fits (against the local map) of the result it replaced and of its own
        self.rescue: tuple[str, float, float] | None = None

    def align_points_to_map(
        self,
        points: np.ndarray,
        voxel_map: VoxelHashMap,
        initial_guess: np.ndarray,
        max_correspondance_distance: float,
        kernel: float,
    ) -> np.ndarray:
        def align(guess: np.ndarray) -> np.ndarray:
            return self.registration.align_points_to_map(
                points, voxel_map, guess, max_correspondance_distance=max_correspondance_distance, kernel=kernel
            )

        pose = align(initial_guess if self.start is None else self.start)
        self.start = None
        self.unmatched, self.rescue = 0.0, None
        if not self.config.rescue:
            return pose
        self.unmatched = self.previous.fraction(points, pose)
        if self.unmatched <= self.config.rescue_unmatched_fraction:
            return pose
        config = self.config
        yaws = [k * config.rescue_yaw_step_deg for k in range(1, config.rescue_yaw_steps + 1)]
        guesses = {
            **self.guesses,
            **{f"yaw {yaw:+g} deg": initial_guess @ _yawed(yaw) for yaw in sorted(yaws + [-y for y in yaws], key=abs)},
        }
        # The local map, not the previous scan, decides whether to retry and which trial wins: in an open scene the
        # previous scan's sparse distant points judged a start from "no motion" better than the true motion
        # (simulated KITTI 06, frame 697), and that wrong pose then sat in the local map for good; and each trial is
        # a full registration, often from far off. A trial must fit clearly better, and not be a failed
        # registration itself (a scene that jumped farther than any guess reaches can fit a turned pose slightly
        # better).
        local_map = MapFit(voxel_map, config.match_distance)
        unmatched = local_map.unmatched(points, pose)
        if unmatched <= config.rescue_unmatched_fraction:
            return pose  # the denser local map confirms the pose: a sparse scene, not a failed registration
        best = (min(unmatched - config.rescue_min_improvement, config.max_unmatched_fraction), None, pose)
        for name, guess in guesses.items():
            if np.allclose(guess, initial_guess, atol=1e-6):
                continue  # the same start gives the same result
            trial = align(guess)
            trial_unmatched = local_map.unmatched(points, trial)
            if trial_unmatched < best[0]:
                best = (trial_unmatched, name, trial)
        if best[1] is not None:
            self.rescue = (best[1], unmatched, best[0])
            pose = best[2]
            self.unmatched = self.previous.fraction(points, pose)
        return pose

    def remember(self, scan: np.ndarray, pose: np.ndarray) -> None:
        """The registered frame's scan (KISS-ICP's map voxels) and pose: the next frame's previous scan."""
        if self.config.rescue:
            self.previous.remember(scan, pose)


class MapFit:
    """``unmatched(points, pose)``: the share of a scan (sensor frame, placed by ``pose``) farther than ``distance`` from
    the points of KISS-ICP's local map. One kd-tree over the map, built only for a frame whose registration is in
    doubt (~100k points, tens of milliseconds)."""

    def __init__(self, voxel_map: VoxelHashMap, distance: float):
        self.tree = cKDTree(voxel_map.point_cloud(), balanced_tree=False, compact_nodes=False)
        self.distance = distance

    def unmatched(self, points: np.ndarray, pose: np.ndarray) -> float:
        if not len(points):
            return 0.0
        distances, _ = self.tree.query(transform_points(pose, points), distance_upper_bound=self.distance)
        return float(np.mean(np.isinf(distances)))


def _yawed(degrees: float) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = Rotation.from_euler("z", degrees, degrees=True).as_matrix()
    return out


class _KissICP(KissICP):
    """KISS-ICP that keeps the scan it voxelized for its local map (the mapping pipeline's submaps reuse it) and
    registers through ``RegistrationRescue``."""

    last_downsampled: np.ndarray = np.zeros((0, 3))

    def __init__(self, config: KISSConfig, odometry: OdometryConfig):
        super().__init__(config)
        self.registration = RegistrationRescue(self.registration, odometry)
        if odometry.threshold_range is not None:
            # KISS-ICP's adaptive threshold counts a model deviation's rotation as the displacement of a point at
            # data.max_range. Most structure that registration matches lies far closer: at the full range, the
            # constant-velocity guess's misses in the corners of a low-rate drive inflate the threshold for long
            # after, and the wide correspondences let registration slip along the following streets. data.max_range
            # also crops the scan, so the threshold gets its own copy of the config.
            threshold_config = config.model_copy(deep=True)
            threshold_config.data.max_range = odometry.threshold_range
            self.adaptive_threshold = get_threshold_estimator(threshold_config)

    def voxelize(self, iframe):
        source, self.last_downsampled = super().voxelize(iframe)
        return source, self.last_downsampled


class Odometry:
    """``register_frame(frame) -> world_T_sensor`` at the frame's stamp (first frame at the identity).

    ``start``: how the drive starts (``register_start``; None: standing still, an empty local map). ``rescue``: the
    last frame's ``Rescue`` (None when its constant-velocity registration was kept); ``rescues``: all of them."""

    def __init__(self, odometry: OdometryConfig, data: DataConfig, start: OdometryStart | None = None):
        self.odometry_config = odometry
        self.data_config = data
        self._icp = _KissICP(kiss_config(odometry, data), odometry)
        if start is not None:
            self._icp.last_delta = start.motion
            if len(start.local_map):
                # The first frame registers to the start's map from the identity; a frame "before" it, one motion
                # back, makes the start's motion its deskew and the constant-velocity guess of the second.
                self._icp.local_map.add_points(start.local_map)
                self._icp.last_pose = inv(start.motion)
        self._world_T_kiss: np.ndarray | None = None  # puts the first frame's stamp at the identity
        self._registration: RegistrationRescue = self._icp.registration
        self.downsample_voxel = 0.5 * self._icp.config.mapping.voxel_size  # KISS-ICP's voxel for its map
        self.poses: list[np.ndarray] = []
        self._stamps: list[float] = []
        self._scan = np.zeros((0, 3))  # the last deskewed, range-cropped scan, sensor frame at mid-sweep ...
        self._stamp_T_reference = np.eye(4)  # ... and that frame in the stamp's
        self._good_motion: tuple[np.ndarray, float] | None = None  # the last well-fitting frame's motion, seconds
        self._fitted = False  # a frame after the first has fitted the previous scan well
        self._refine_deskew = False  # the last registration turned far from its guess: deskew the next with its own
        self.refined_deskews = 0  # frames deskewed with their own motion
        # The last frame's rotation (deg) between the motion its scan was deskewed with and the motion registration
        # found (0 where a scan is not deskewed): what the deskew got wrong, large at the onset of a sharp turn.
        self.deskew_error_deg = 0.0
        self.rescue: Rescue | None = None
        self.rescues: list[Rescue] = []

    def _seconds(self, earlier: float, later: float) -> float:
        """Seconds between two stamps; the nominal frame period where the stamps cannot tell."""
        return later - earlier if np.isfinite(later - earlier) and later > earlier else self.data_config.frame_period

    def _frame_interval(self) -> float:
        """Seconds between the last two frames (the span of ``last_delta``)."""
        return self._seconds(*self._stamps[-2:]) if len(self._stamps) >= 2 else self.data_config.frame_period

    def register_frame(self, frame: Frame) -> np.ndarray:
        points, stamp_T_reference = frame.points, np.eye(4)
        elapsed = self._seconds(self._stamps[-1], float(frame.stamp)) if self._stamps else self.data_config.frame_period
        deskew_motion = None  # the motion since the last frame that the scan was deskewed with
        if self.odometry_config.deskew and frame.times is not None and len(frame.times):
            velocity, seconds = self._icp.last_delta, self._frame_interval()  # identity for the first two frames
            reference = 0.5 * float(frame.times.min() + frame.times.max())  # mid-sweep (see the module docstring)
            points = deskew_scan(frame.points, frame.times, velocity, seconds, reference)
            if self._refine_deskew:
                motion = self._registered_motion(points)
                velocity = scaled_motion(motion, seconds / elapsed)
                points = deskew_scan(frame.points, frame.times, velocity, seconds, reference)
                self._registration.start = self._icp.last_pose @ motion  # where that registration ended
                self.refined_deskews += 1
            stamp_T_reference = scaled_motion(velocity, reference / seconds)
            deskew_motion = scaled_motion(velocity, elapsed / seconds)
        guess = self._icp.last_pose @ self._icp.last_delta
        self._registration.guesses = self._rescue_guesses(elapsed)
        self._scan, _ = self._icp.register_frame(points, np.array([]))
        self._registered(float(frame.stamp), elapsed)
        registered = self._icp.last_delta  # the motion since the last frame
        self.deskew_error_deg = 0.0 if deskew_motion is None else np.degrees(pose_error(deskew_motion, registered)[1])
        limit = self.odometry_config.deskew_refine_deg
        turned = Rotation.from_matrix((inv(guess) @ self._icp.last_pose)[:3, :3]).magnitude()
        self._refine_deskew = limit is not None and len(self._stamps) >= 1 and np.degrees(turned) > limit
        self._stamp_T_reference = stamp_T_reference
        if self._world_T_kiss is None:  # KISS-ICP places the first scan at its first guess
            self._world_T_kiss = stamp_T_reference @ inv(self._icp.last_pose)
        pose = self._world_T_kiss @ self._icp.last_pose @ inv(stamp_T_reference)
        self.poses.append(pose)
        self._stamps.append(float(frame.stamp))
        return pose

    def _registered_motion(self, points: np.ndarray) -> np.ndarray:
        """The motion since the last frame that registering ``points`` (deskewed) to the local map gives, as
        KISS-ICP registers a frame (its range crop, voxels, guess and threshold) but writing nothing."""
        icp = self._icp
        source, _ = KissICP.voxelize(icp, icp.preprocessor.preprocess(points, np.array([]), icp.last_delta))
        sigma = icp.adaptive_threshold.get_threshold()
        pose = self._registration.registration.align_points_to_map(
            points=source,
            voxel_map=icp.local_map,
            initial_guess=icp.last_pose @ icp.last_delta,
            max_correspondance_distance=3 * sigma,
            kernel=sigma,
        )
        return inv(icp.last_pose) @ pose

    def _rescue_guesses(self, elapsed: float) -> dict[str, np.ndarray]:
        """Initial guesses besides the constant-velocity one, for a poor registration ``elapsed`` seconds after
        the last frame: no motion (a stop, a spliced log), and the last well-fitting frame's velocity over the
        real interval (dropped frames, or a poor last frame whose motion the constant-velocity guess repeats);
        and until a frame fits well after the first (which has nothing to fit), driving forwards at
        ``odometry.rescue_start_speeds``."""
        guesses = {"no motion": self._icp.last_pose}
        if self._good_motion is not None:
            motion, seconds = self._good_motion
            guesses["last good velocity"] = self._icp.last_pose @ scaled_motion(motion, elapsed / seconds)
        if not self._fitted:
            for speed in self.odometry_config.rescue_start_speeds:
                forward = np.eye(4)
                forward[0, 3] = speed * elapsed
                guesses[f"forward {speed:g} m/s"] = self._icp.last_pose @ forward
        return guesses

    def _registered(self, stamp: float, elapsed: float) -> None:
        registration = self._registration
        self.rescue = None
        if registration.rescue is not None:
            self.rescue = Rescue(stamp, *registration.rescue)
            self.rescues.append(self.rescue)
            logger.info(
                "odometry rescued at stamp %.3f s: the constant-velocity registration left %.0f%% of the scan "
                "unmatched by the local map, a start from %s %.0f%%",
                stamp, 100 * self.rescue.unmatched_before, self.rescue.guess, 100 * self.rescue.unmatched_after,
            )  # fmt: skip
        if registration.unmatched <= self.odometry_config.rescue_unmatched_fraction:
            self._good_motion = (self._icp.last_delta, elapsed)
            self._fitted = self._fitted or bool(self._stamps)  # the first frame is always "well fitting"
        registration.remember(self._icp.last_downsampled, self._icp.last_pose)

    @property
    def last_scan(self) -> np.ndarray:
        """The last deskewed, range-cropped scan (N, 3), sensor frame at the stamp."""
        return transform_points(self._stamp_T_reference, self._scan)

    @property
    def last_scan_downsampled(self) -> np.ndarray:
        """``last_scan`` as KISS-ICP voxelized it for its map: one point per ``downsample_voxel`` voxel."""
        return transform_points(self._stamp_T_reference, self._icp.last_downsampled)

    @property
    def last_delta(self) -> np.ndarray:
        """Motion between the last two frames' stamps (previous -> last; identity before two frames)."""
        return inv(self.poses[-2]) @ self.poses[-1] if len(self.poses) >= 2 else np.eye(4)


@dataclass(frozen=True)
class OdometryStart:
    """How a drive starts (``register_start``): its motion over one ``data.frame_period``, and the local map around
    the first frame (points, in its sensor frame at mid-sweep; none: an empty map) that ``Odometry`` starts from."""

    motion: np.ndarray
    local_map: np.ndarray


def register_start(frames: Iterable[Frame], odometry: OdometryConfig, data: DataConfig) -> OdometryStart | None:
    """The start of a drive from its first few ``frames``, registered once by a throwaway ``Odometry``: the motion
    at their end, and no local map. With ``odometry.start_map_frames``, the first half of them is then registered
    again, last to first, by a KISS-ICP whose local map holds the second half's scans where the throwaway odometry
    placed them (after its own start-up error): the start's local map and the motion at the first frame. None for
    fewer than three frames (the first two registrations carry the start-up error themselves)."""
    frames = list(frames)
    if len(frames) < 3:
        return None
    scratch = Odometry(odometry, data)
    poses, scans, stamps = [], [], []  # KISS-ICP's poses (mid-sweep) and map voxels of each frame
    for frame in frames:
        scratch.register_frame(frame)
        poses.append(scratch._icp.last_pose.copy())
        scans.append(scratch._icp.last_downsampled)
        stamps.append(float(frame.stamp))
    if not odometry.start_map_frames:
        motion = scaled_motion(scratch.last_delta, data.frame_period / scratch._seconds(*stamps[-2:]))
        return OdometryStart(motion, np.zeros((0, 3)))
    half = len(frames) // 2
    backward = KissICP(kiss_config(odometry, data))
    for j in range(half, len(frames)):
        backward.local_map.update(scans[j], poses[j])
    velocity, seconds = inv(poses[half]) @ poses[half + 1], scratch._seconds(stamps[half], stamps[half + 1])
    backward.last_pose, backward.last_delta = poses[half].copy(), inv(velocity)
    for i in range(half - 1, -1, -1):
        frame, points = frames[i], frames[i].points
        if odometry.deskew and frame.times is not None and len(frame.times):
            interval = scratch._seconds(stamps[i], stamps[i + 1])
            reference = 0.5 * float(frame.times.min() + frame.times.max())  # mid-sweep, as Odometry deskews
            points = deskew_scan(points, frame.times, scaled_motion(velocity, interval / seconds), interval, reference)
        cropped, _ = backward.register_frame(points, np.array([]))
        poses[i], scans[i] = backward.last_pose.copy(), backward.voxelize(cropped)[1]
    first = inv(poses[0])
    local_map = np.concatenate([transform_points(first @ pose, scan) for pose, scan in zip(poses, scans)])
    motion = scaled_motion(first @ poses[1], data.frame_period / scratch._seconds(stamps[0], stamps[1]))
    return OdometryStart(motion, local_map)
