"""Drive a simulated LiDAR along a route and write a KITTI odometry sequence.

``DriveSimulator(route_poses, sensor, session, seed).scan(i) -> Frame`` is the in-memory core (tests,
training). ``simulate_drive(...)`` writes::

    OUT/sequences/00/velodyne/NNNNNN.bin   float32 x y z reflectance (reflectance in [0, 1])
    OUT/sequences/00/calib.txt             P0..P3 and Tr (KITTI 00's real Tr, velodyne -> camera)
    OUT/sequences/00/times.txt             one stamp per scan (s, first written scan at 0)
    OUT/sequences/00/fields/NNNNNN.npz     ring (uint8, 0 = top beam), time (float32, s after the stamp)
    OUT/poses/00.txt                       ground truth, KITTI camera frame (P_cam = Tr @ P_velo @ inv(Tr))
    OUT/world_T_origin.txt                 the world pose of the first written scan (4x4), also in sim.json
    OUT/sim.json                           route, world family, sensor, session, seed, frames, changes, world summary

Ground truth starts at the identity (KITTI's convention); ``world_T_origin`` relates sessions: the session-1
scan j lies at ``inv(W0) @ W1 @ P1[j]`` in session 0's frame (W = world_T_origin, P = LiDAR poses).

Sessions k > 0 also shift the driving line sideways by a smooth offset of at most ``SimConfig.lateral_offset``
(two sines of the travelled distance, 230 m and 97 m wavelengths, seeded phases); see ``slam.sim.world``
for the world changes. ``world`` picks the world family (``slam.sim.families``): ``"town"``, the training family
and the default, or ``"heldout"``, for evaluation only (never train or tune on it).
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np
import open3d as o3d
from rich.progress import track
from scipy.spatial.transform import Rotation

from slam import __version__
from slam.atomic import atomic_folder
from slam.datasets.base import FrameRange
from slam.datasets.kitti import read_calib_tr
from slam.sim.families import make_world
from slam.sim.routes import Route, load_route, shared_data_dir
from slam.sim.sensors import SensorProfile, get_sensor, measure
from slam.sim.world import LABEL, SESSION_CLASSES, DynamicAgents, MeshArrays
from slam.types import DataError, Frame, inv

# KITTI 00's camera projections (shared data holds only its Tr line); cameras are not simulated.
KITTI00_P = {
    "P0": "7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 0.000000000000e+00 0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00",
    "P1": "7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 -3.861448000000e+02 0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00",
    "P2": "7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 4.538225000000e+01 0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 -1.130887000000e-01 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 3.779761000000e-03",
    "P3": "7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 -3.372877000000e+02 0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 2.369057000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 4.915215000000e-03",
}  # fmt: skip
# KITTI 00's Tr, used when the shared calib is absent (the same numbers as shared/data/kitti/sequences/00/calib.txt).
KITTI00_TR = np.array(
    [[4.276802385584e-04, -9.999672484946e-01, -8.084491683471e-03, -1.198459927713e-02],
     [-7.210626507497e-03, 8.081198471645e-03, -9.999413164504e-01, -5.403984729748e-02],
     [9.999738645903e-01, 4.859485810390e-04, -7.206933692422e-03, -2.921968648686e-01],
     [0.0, 0.0, 0.0, 1.0]]
)  # fmt: skip
SIM_VERSION = 1


def lateral_offsets(poses: np.ndarray, amplitude: float, seed: int, session: int) -> np.ndarray:
    """Smooth sideways offsets (m, |offset| <= amplitude) of a later session's driving line; 0 for session 0."""
    if session == 0 or amplitude == 0:
        return np.zeros(len(poses))
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1))])
    phase = np.random.default_rng([seed & 0xFFFFFFFF, session, 4242]).uniform(0, 2 * np.pi, 2)
    return amplitude * (0.6 * np.sin(2 * np.pi * s / 230.0 + phase[0]) + 0.4 * np.sin(2 * np.pi * s / 97.0 + phase[1]))


class DriveSimulator:
    """Scans of one session's drive along ``route_poses`` (the mapping drive's line, world_T_lidar)."""

    def __init__(self, route_poses: np.ndarray, sensor: str | SensorProfile = "hdl64", session: int = 0, seed: int = 0,
                 stamps: np.ndarray | None = None, lateral_offset: float = 0.3, repeat: float | None = None,
                 world: str = "town"):  # fmt: skip
        self.sensor = get_sensor(sensor) if isinstance(sensor, str) else sensor
        self.session, self.seed = int(session), int(seed)
        route_poses = np.asarray(route_poses, dtype=float)
        if route_poses.ndim != 3 or route_poses.shape[1:] != (4, 4) or len(route_poses) < 2:
            raise ValueError(f"route poses must be (T >= 2, 4, 4), got {route_poses.shape}")
        self.world = make_world(world, route_poses, seed, session, repeat)  # repeat: see StreetWorld
        self.agents = DynamicAgents(self.world, session, seed)
        self.stamps = np.arange(len(route_poses)) * self.sensor.period if stamps is None else np.asarray(stamps, float)
        offsets = lateral_offsets(route_poses, lateral_offset, seed, session)
        self.poses = route_poses.copy()
        self.poses[:, :3, 3] += offsets[:, None] * _horizontal_left(route_poses)
        self.lateral = offsets

    def __len__(self) -> int:
        return len(self.poses)

    def _column_poses(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """World rotation (C, 3, 3) and origin (C, 3) of every azimuth column: the sensor moves during the sweep,
        at constant velocity between consecutive route poses (a sweep longer than the route's pose interval, as
        a 5 Hz sensor's on 10 Hz poses, spans several of them)."""
        last = len(self.poses) - 1
        if index == last:  # last scan: keep the previous motion
            start, delta = self.poses[index], inv(self.poses[index - 1]) @ self.poses[index]
            return self._moved(start, delta, self.sensor.column_times, self.stamps[index] - self.stamps[index - 1])
        times = self.stamps[index] + self.sensor.column_times
        segments = np.clip(np.searchsorted(self.stamps, times, side="right") - 1, index, last - 1)
        rotations = np.empty((len(times), 3, 3))
        origins = np.empty((len(times), 3))
        for j in np.unique(segments):
            columns = segments == j
            start, delta = self.poses[j], inv(self.poses[j]) @ self.poses[j + 1]
            rotations[columns], origins[columns] = self._moved(
                start, delta, times[columns] - self.stamps[j], self.stamps[j + 1] - self.stamps[j]
            )
        return rotations, origins

    def _moved(self, start: np.ndarray, delta: np.ndarray, seconds: np.ndarray, dt: float):
        """Rotations and origins ``seconds`` after ``start`` when the motion ``delta`` takes ``dt`` seconds."""
        fraction = seconds / (dt if dt > 0 else self.sensor.period)
        rotations = Rotation.from_rotvec(
            fraction[:, None] * Rotation.from_matrix(delta[:3, :3]).as_rotvec()
        ).as_matrix()
        return start[:3, :3] @ rotations, start[:3, 3] + (fraction[:, None] * delta[:3, 3]) @ start[:3, :3].T

    def scan(self, index: int) -> Frame:
        """Scan ``index`` in the sensor frame at each point's firing time (as a real sensor delivers it)."""
        if not 0 <= index < len(self):
            raise IndexError(f"scan {index} outside the route's {len(self)} poses")
        sensor = self.sensor
        local = sensor.beam_directions  # (R, C, 3)
        rotations, origins = self._column_poses(index)
        # per column: (R, 3) beams @ R_c^T, batched over columns
        directions = np.matmul(local.transpose(1, 0, 2), rotations.astype(np.float32).transpose(0, 2, 1)).transpose(
            1, 0, 2
        )
        rays = np.concatenate([np.broadcast_to(origins.astype(np.float32), directions.shape), directions], axis=-1)
        rays = o3d.core.Tensor(np.ascontiguousarray(rays.reshape(-1, 6)))
        xy = self.poses[index, :2, 3]
        scene, mesh = self.world.scene(xy, sensor.max_range)
        hits = scene.cast_rays(rays, nthreads=0)
        t_hit = hits["t_hit"].numpy()
        primitive = hits["primitive_ids"].numpy()
        normals = hits["primitive_normals"].numpy()
        valid = np.isfinite(t_hit)
        reflectance = np.zeros_like(t_hit)
        reflectance[valid] = mesh.reflectance[primitive[valid]]
        dynamic = self.agents.mesh_at(float(self.stamps[index]), xy, sensor.max_range)
        if dynamic is not None:  # moving objects: a small scene of their own, nearest hit wins
            moving = _cast(dynamic, rays)
            closer = moving["t_hit"].numpy() < t_hit
            t_hit = np.where(closer, moving["t_hit"].numpy(), t_hit)
            normals[closer] = moving["primitive_normals"].numpy()[closer]
            reflectance[closer] = dynamic.reflectance[0]
        flat = directions.reshape(-1, 3)
        cos_incidence = (normals * flat).sum(axis=1)
        rng = np.random.default_rng([self.seed & 0xFFFFFFFF, self.session, index, 17])
        keep, ranges, intensity = measure(sensor, t_hit, cos_incidence, reflectance, rng)
        points = (local.reshape(-1, 3)[keep] * ranges[keep, None]).astype(np.float64)
        ring = np.repeat(np.arange(sensor.rings, dtype=np.int16), sensor.azimuth_steps)[keep]
        times = np.tile(sensor.column_times, sensor.rings)[keep]
        return Frame(points, float(self.stamps[index]), intensity[keep], ring, times, source=f"sim:{index}")


def _cast(mesh: MeshArrays, rays: o3d.core.Tensor) -> dict:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices), o3d.core.Tensor(mesh.triangles))
    return scene.cast_rays(rays, nthreads=0)


def _horizontal_left(poses: np.ndarray) -> np.ndarray:
    left = poses[:, :3, 1].copy()
    left[:, 2] = 0.0
    return left / np.maximum(np.linalg.norm(left, axis=1, keepdims=True), 1e-9)


def kitti_tr() -> np.ndarray:
    calib = shared_data_dir() / "kitti" / "sequences" / "00" / "calib.txt"
    return read_calib_tr(calib) if calib.is_file() else KITTI00_TR


def _pose_lines(poses: np.ndarray) -> str:
    return "".join(" ".join(f"{v:.9e}" for v in p[:3, :4].ravel()) + "\n" for p in poses)


# What a returned point costs on disk: x, y, z, intensity (float32) in the .bin, ring (uint8) and time (float32) in
# the fields .npz. Every ray returning gives the bound (HDL-64: 2.80 MB a scan; written logs take ~2.67 MB).
BYTES_PER_POINT = 16 + 1 + 4


def check_disk_space(out: Path, scans: int, profile: SensorProfile) -> None:
    """Raise DataError, before anything is written, when ``scans`` scans of ``profile`` may not fit on the disk that
    will hold ``out``: a full disk would otherwise stop the simulation hours in, with nothing to show."""
    needed = scans * profile.rings * profile.azimuth_steps * BYTES_PER_POINT
    existing = next(parent for parent in [out, *out.absolute().parents] if parent.exists())
    free = shutil.disk_usage(existing).free
    if needed > free:
        raise DataError(
            f"{out}: {scans} scans of the {profile.name} need up to {needed / 1e9:.1f} GB, and its disk has "
            f"{free / 1e9:.1f} GB free (simulate fewer frames, e.g. --frames ::4, or write elsewhere)"
        )


def simulate_drive(
    route: str,
    sensor: str,
    session: int,
    out: Path,
    frames: FrameRange | None = None,
    seed: int = 0,
    progress: bool = True,
    overwrite: bool = False,
    lateral_offset: float = 0.3,
    frame_spacing: float = 0.0,
    on_scan=None,
    repeat: float | None = None,
    world: str = "town",
) -> Path:
    """Simulate ``route`` with ``sensor`` and write a KITTI sequence to ``out`` (atomically); returns ``out``.

    Written into a hidden folder beside ``out``, renamed into place at the end (``slam.atomic``): a failure leaves
    nothing behind, and an existing log at ``out`` (``overwrite``) stays whole until the new one is complete.
    ``progress`` shows a progress bar (the CLI draws its own through ``on_scan``).

    ``on_scan(i, frame, world_T_lidar)`` is called after each scan is written (progress, visualization).
    ``repeat``: the world repeats with this period (m), see ``StreetWorld`` (perceptual-aliasing tests).
    ``world``: the world family, ``"town"`` (training) or ``"heldout"`` (evaluation only), see ``slam.sim.families``.
    """
    out = Path(out)
    if out.exists() and not overwrite:
        raise DataError(f"{out}: already exists (pass --overwrite to replace it)")
    if session < 0:
        raise ValueError(f"session must be >= 0, got {session}")
    profile = get_sensor(sensor)
    loaded: Route = load_route(route, frame_spacing)
    try:
        indices = (frames or FrameRange()).indices(len(loaded))
    except ValueError as exc:
        raise ValueError(f"route {route} ({len(loaded)} poses): {exc}") from None
    check_disk_space(out, len(indices), profile)
    simulator = DriveSimulator(loaded.poses, profile, session, seed, loaded.stamps, lateral_offset, repeat, world)
    Tr = kitti_tr()
    with atomic_folder(out) as tmp:
        sequence = tmp / "sequences" / "00"
        (sequence / "velodyne").mkdir(parents=True)
        (sequence / "fields").mkdir()
        (tmp / "poses").mkdir()
        started, points = time.perf_counter(), 0
        steps = track(indices, description=f"simulating {route}", transient=True) if progress else indices
        for written, index in enumerate(steps):
            frame = simulator.scan(int(index))
            cloud = np.column_stack([frame.points, frame.intensity]).astype(np.float32)
            cloud.tofile(sequence / "velodyne" / f"{written:06d}.bin")
            np.savez(
                sequence / "fields" / f"{written:06d}.npz",
                ring=frame.ring.astype(np.uint8),
                time=frame.times.astype(np.float32),
            )
            points += len(frame)
            if on_scan is not None:
                on_scan(written, frame, simulator.poses[index])
        elapsed = time.perf_counter() - started
        world_T_origin = simulator.poses[indices[0]]
        relative = inv(world_T_origin) @ simulator.poses[indices]
        (tmp / "poses" / "00.txt").write_text(_pose_lines(Tr @ relative @ np.linalg.inv(Tr)))  # exact identity first
        (sequence / "times.txt").write_text(
            "".join(f"{t:.6e}\n" for t in simulator.stamps[indices] - simulator.stamps[indices[0]])
        )
        (sequence / "calib.txt").write_text(
            "".join(f"{k}: {v}\n" for k, v in KITTI00_P.items())
            + "Tr: "
            + " ".join(f"{v:.12e}" for v in Tr[:3].ravel())
            + "\n"
        )
        np.savetxt(tmp / "world_T_origin.txt", world_T_origin)
        meta = {
            "version": SIM_VERSION,
            "locnet_slam_version": __version__,
            "route": route,
            "world_family": world,
            "route_poses": len(loaded),
            "route_length_m": loaded.length,
            "frame_spacing_m": frame_spacing,
            "sensor": {"name": profile.name, "rings": profile.rings, "azimuth_steps": profile.azimuth_steps,
                       "max_range_m": profile.max_range, "elevations_deg": list(profile.elevations_deg),
                       "range_noise_m": profile.range_noise, "dropout": profile.dropout},
            "session": session,
            "seed": seed,
            "repeat_m": repeat,
            "frames": {"selection": str(frames or FrameRange()), "route_indices": [int(i) for i in indices]},
            "world_T_origin": world_T_origin.tolist(),
            "changes": _changes(session, lateral_offset, simulator.lateral[indices]),
            "world": simulator.world.summary(),
            "scans": len(indices),
            "points": points,
            "seconds": elapsed,
        }  # fmt: skip
        (tmp / "sim.json").write_text(json.dumps(meta, indent=1))
    return out


def _changes(session: int, lateral_offset: float, offsets: np.ndarray) -> dict:
    if session == 0:
        return {"description": "mapping drive: no changes"}
    return {
        "description": "later session of the same world; only these object classes differ from session 0",
        "classes": list(SESSION_CLASSES),
        "parked_car": "each gone with p=0.15, moved 2-6 m along the curb with p=0.15",
        "new_object": "new parked cars, bins/containers, barriers (~1 per 100 m of street side)",
        "tree": "vegetation scaled by 0.75-1.25 (crown radius; hedge height and bush size in the held-out family)",
        "dynamic": "moving vehicles (4-12 m/s, lanes at 2.6-3.4 m beside the route) and pedestrians on sidewalks",
        "lateral_offset": {"max_m": lateral_offset, "wavelengths_m": [230.0, 97.0],
                           "applied_min_m": float(offsets.min()), "applied_max_m": float(offsets.max())},
        "unchanged": [name for name in LABEL if name not in SESSION_CLASSES],
    }  # fmt: skip
