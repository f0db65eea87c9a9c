"""Routes the simulator drives: (T, 4, 4) ``world_T_lidar`` poses plus stamps.

- ``town``: a built-in ~1.65 km drive through a small town, 1 m per frame (10 m/s at 10 Hz), without U-turns. It
  loops a block, explores a second block, re-drives part of the first block's north street in the opposite
  direction, cuts through the block and re-drives the end of the first street in the same direction.
- ``procedural:<seed>``: training drives, a random walk (no U-turns) over a jittered, rotated street graph
  with missing links; walks on such small graphs revisit streets in both directions.
- ``kitti00 kitti02 kitti05 kitti06 kitti08``: the real KITTI ground-truth trajectories (camera poses turned
  into LiDAR poses with the sequence's ``Tr``), from ``shared/data/kitti``, with consistent heights: the GPS/INS
  heights disagree by up to 5 m where 02 and 08 revisit a street (1 m on 00), which made the simulator build a
  different road and buildings for each pass (see ``consistent_heights``); and with the sensor level on the
  simulated road (``road_attitude``): KITTI's pitch and roll follow the real road, which the simulated one only
  approximates. x, y and the heading are KITTI's.
- any other string: a trajectory file (KITTI 12-number lines or TUM ``t x y z qx qy qz qw``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import sparse
from scipy.ndimage import gaussian_filter1d
from scipy.sparse.linalg import spsolve
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation, Slerp

from slam.datasets.kitti import camera_to_lidar_poses, read_calib_tr
from slam.trajectory_io import read_trajectory
from slam.types import DataError

SENSOR_HEIGHT = 1.73  # KITTI's LiDAR above the road (m)
SPEED = 10.0  # m/s of the built-in routes
RATE = 10.0  # Hz
KITTI_ROUTES = {"kitti00": ("00", "00-02"), "kitti02": ("02", "00-02"), "kitti05": ("05", "04-10"),
                "kitti06": ("06", "04-10"), "kitti08": ("08", "04-10")}  # fmt: skip


def shared_data_dir() -> Path:
    return Path(__file__).resolve().parents[2].parent / "shared" / "data"


@dataclass
class Route:
    name: str
    poses: np.ndarray  # (T, 4, 4) world_T_lidar
    stamps: np.ndarray  # (T,) seconds

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def length(self) -> float:
        return float(np.linalg.norm(np.diff(self.poses[:, :3, 3], axis=0), axis=1).sum())


def load_route(name: str, frame_spacing: float = 0.0) -> Route:
    """The named built-in route, KITTI trajectory or trajectory file; resampled every ``frame_spacing`` m if > 0."""
    if name == "town":
        route = _from_polyline("town", _TOWN_WAYPOINTS)
    elif name.startswith("procedural:"):
        try:
            seed = int(name.split(":", 1)[1])
        except ValueError:
            raise ValueError(f"route {name!r}: expected procedural:<integer seed>") from None
        route = _from_polyline(name, _procedural_waypoints(seed))
    elif name in KITTI_ROUTES:
        route = _kitti_route(name)
    elif name.startswith("kitti") and not Path(name).exists():
        raise ValueError(f"unknown route {name!r}; known: town, procedural:<seed>, {', '.join(KITTI_ROUTES)} or a file")
    else:
        path = Path(name)
        if not path.is_file():
            raise DataError(
                f"{path}: no such trajectory file (routes: town, procedural:<seed>, {', '.join(KITTI_ROUTES)})"
            )
        poses, stamps = read_trajectory_file(path)
        route = Route(path.name, poses, stamps)
    return resample(route, frame_spacing) if frame_spacing > 0 else route


# --- built-in routes ----------------------------------------------------------------------------------

# No U-turns: a 180-degree turn within a few metres is not how cars drive and breaks scan matching.
_TOWN_WAYPOINTS = np.array(
    [(0, 0), (220, 0), (220, 160), (0, 160), (0, 0),  # block loop, counter-clockwise
     (-60, -40), (-170, 10), (-170, 160),  # second block (one diagonal street)
     (0, 160), (120, 160),  # part of the block's north street again, opposite direction
     (120, 0), (220, 0)],  # a cross street, then the end of the first street again, same direction
    dtype=float,
)  # fmt: skip


def _terrain_height(xy: np.ndarray) -> np.ndarray:
    """Gentle hills as a function of position, so that revisits drive at the same height."""
    return 2.5 * np.sin(xy[:, 0] / 140.0) + 1.5 * np.cos(xy[:, 1] / 110.0 + 0.7)


def _from_polyline(name: str, waypoints: np.ndarray, corner_radius: float = 10.0) -> Route:
    # Densify at 0.5 m, round the corners with a Gaussian filter, then resample at 1 m per frame.
    segments = [
        np.linspace(a, b, max(int(np.linalg.norm(b - a) / 0.5), 2), endpoint=False)
        for a, b in zip(waypoints[:-1], waypoints[1:])
    ]
    dense = np.vstack(segments + [waypoints[-1:]])
    dense = gaussian_filter1d(dense, sigma=corner_radius / 0.5 / 1.5, axis=0, mode="nearest")
    xy = _resample_polyline(dense, SPEED / RATE)
    xyz = np.column_stack([xy, _terrain_height(xy) + SENSOR_HEIGHT])
    return Route(name, _poses_along(xyz), np.arange(len(xyz)) / RATE)


def _resample_polyline(points: np.ndarray, spacing: float) -> np.ndarray:
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    samples = np.arange(0.0, s[-1], spacing)
    return np.column_stack([np.interp(samples, s, points[:, k]) for k in range(points.shape[1])])


def _poses_along(xyz: np.ndarray) -> np.ndarray:
    """Poses looking along the path's tangent, pitched with the slope, no roll."""
    tangent = np.gradient(xyz, axis=0)
    yaw = np.arctan2(tangent[:, 1], tangent[:, 0])
    pitch = -np.arctan2(tangent[:, 2], np.linalg.norm(tangent[:, :2], axis=1))
    poses = np.tile(np.eye(4), (len(xyz), 1, 1))
    poses[:, :3, :3] = Rotation.from_euler("ZY", np.column_stack([yaw, pitch])).as_matrix()
    poses[:, :3, 3] = xyz
    return poses


def _procedural_waypoints(seed: int, nodes: int = 6, target_length: float = 1500.0) -> np.ndarray:
    """A random walk over a jittered grid of streets (rotated, some links removed), distinct from ``town``."""
    rng = np.random.default_rng([seed, 7919])
    spacing = rng.uniform(70.0, 140.0)
    gx, gy = np.meshgrid(np.arange(nodes), np.arange(nodes), indexing="ij")
    grid = np.column_stack([gx.ravel(), gy.ravel()]) * spacing
    grid += rng.normal(0.0, spacing * rng.uniform(0.05, 0.25), grid.shape)  # grid-ish to organic
    angle = rng.uniform(0, np.pi)
    grid = grid @ np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]).T
    links = {i: [] for i in range(nodes * nodes)}
    for i in range(nodes * nodes):
        x, y = divmod(i, nodes)
        for j in ([i + nodes] if x + 1 < nodes else []) + ([i + 1] if y + 1 < nodes else []):
            if rng.random() > 0.2:
                links[i].append(j)
                links[j].append(i)
    current = previous = int(rng.choice([i for i, near in links.items() if len(near) >= 2]))
    walk, length = [current], 0.0
    while length < target_length:
        options = [j for j in links[current] if j != previous] or links[current]  # U-turn only at dead ends
        previous, current = current, int(rng.choice(options))
        length += float(np.linalg.norm(grid[current] - grid[previous]))
        walk.append(current)
    return grid[walk]


# --- KITTI trajectories and files -----------------------------------------------------------------------


def _kitti_route(name: str) -> Route:
    sequence, calib = KITTI_ROUTES[name]
    root = shared_data_dir() / "kitti"
    pose_file = root / "poses" / f"{sequence}.txt"
    if not pose_file.is_file():
        raise DataError(f"{pose_file}: KITTI poses for route {name} not found (shared data missing?)")
    Tr = read_calib_tr(root / "calib" / f"{calib}.txt")
    camera_poses, _ = read_trajectory_file(pose_file)
    stamps = np.loadtxt(root / "poses" / f"{sequence}_times.txt", ndmin=1)
    return Route(
        name, road_attitude(consistent_heights(bounded_grade(camera_to_lidar_poses(camera_poses, Tr)))), stamps
    )


def bounded_grade(poses: np.ndarray, max_grade: float = 0.2, noise: float = 0.005) -> np.ndarray:
    """``poses`` whose height changes by at most ``max_grade`` times each step's horizontal travel, plus
    ``noise`` metres; the excess climb is taken out of that step and every later one.

    The world's ground follows the route's heights, so a GPS altitude drift becomes terrain. KITTI 08's ground
    truth climbs at a steady 1.8 m/s for its first 7 s whatever the car's speed: 10 m over 25 m of road, 4.4 m
    of it while the car rolled 1.3 m, which built a wall of ground around the road that no odometry can
    follow. The other routes (00, 02, 05, 06) have no such step and come back unchanged.
    """
    z = poses[:, 2, 3]
    climb = np.diff(z)
    limit = max_grade * np.linalg.norm(np.diff(poses[:, :2, 3], axis=0), axis=1) + noise
    excess = climb - np.clip(climb, -limit, limit)
    if not excess.any():
        return poses
    out = poses.copy()
    out[1:, 2, 3] -= np.cumsum(excess)
    return out


def road_attitude(poses: np.ndarray, baseline: float = 2.0) -> np.ndarray:
    """``poses`` pitched with the route's own slope (over +-``baseline`` m of travel), without roll, same heading.

    The simulated ground is the route's height profile, level across the street. KITTI's recorded attitude
    leaves the sensor tilted 1.7-2.5 deg (median) against that ground, by an amount that changes with the driving
    direction (the world frame is the first, tilted, LiDAR frame; GPS heights drift), and the ring histograms
    of two scans of one place then differ as if they were 5-10 m apart, on reverse revisits above all.
    """
    xyz = poses[:, :3, 3]
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xyz[:, :2], axis=0), axis=1))]
    moving = np.r_[True, np.diff(s) > 1e-6]  # stops repeat s; np.interp needs it increasing
    ahead, behind = np.minimum(s + baseline, s[-1]), np.maximum(s - baseline, 0.0)
    rise = np.interp(ahead, s[moving], xyz[moving, 2]) - np.interp(behind, s[moving], xyz[moving, 2])
    pitch = -np.arctan2(rise, np.maximum(ahead - behind, 1e-6))
    yaw = np.arctan2(poses[:, 1, 0], poses[:, 0, 0])
    out = poses.copy()
    out[:, :3, :3] = Rotation.from_euler("ZY", np.column_stack([yaw, pitch])).as_matrix()
    return out


def consistent_heights(poses: np.ndarray, radius: float = 10.0, min_travel: float = 50.0) -> np.ndarray:
    """``poses`` with heights that agree wherever the trajectory comes back within ``radius`` m (horizontally).

    The world's ground is interpolated from the route's heights, so two passes of one street at heights 4 m
    apart would see a blend of both roads and buildings sunk or floating: not the same place. A 1-D pose graph
    fixes it: height corrections c (c_0 = 0) with c_k+1 - c_k = 0 between consecutive poses (keep every step's
    climb) and z_i + c_i = z_j + c_j where j is the nearest pose of another pass (>= ``min_travel`` m of travel
    away; nearest, so the pair lies across the street, not along its slope), solved by sparse least squares:
    the disagreement spreads thinly over each loop. Assumes no bridges over the route.
    """
    xyz = poses[:, :3, 3]
    travelled = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xyz, axis=0), axis=1))]
    k = min(len(poses), 128)  # enough neighbours to see past a pass's own samples (stops pile them up)
    distance, neighbour = cKDTree(xyz[:, :2]).query(xyz[:, :2], k=k, distance_upper_bound=radius)
    other = np.isfinite(distance)
    other[other] = np.abs(travelled[neighbour[other]] - np.repeat(travelled, k).reshape(-1, k)[other]) >= min_travel
    first = np.argmax(other, axis=1)  # neighbours come sorted by distance
    i = np.flatnonzero(other[np.arange(len(poses)), first])
    if len(i) == 0:
        return poses
    j = neighbour[i, first[i]]
    n, steps = len(poses), np.arange(len(poses) - 1)
    rows = np.r_[steps, steps, n - 1 + np.arange(len(i)).repeat(2)]
    columns = np.r_[steps + 1, steps, np.column_stack([i, j]).ravel()]
    values = np.r_[np.ones(n - 1), -np.ones(n - 1), np.tile([1.0, -1.0], len(i))]
    A = sparse.csr_matrix((values, (rows, columns)), shape=(n - 1 + len(i), n))[:, 1:]  # c_0 = 0: the start stays
    b = np.r_[np.zeros(n - 1), xyz[j, 2] - xyz[i, 2]]
    out = poses.copy()
    out[1:, 2, 3] += spsolve((A.T @ A).tocsc(), A.T @ b)
    return out


def read_trajectory_file(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Poses and stamps of a KITTI or TUM trajectory file (KITTI files: 10 Hz stamps)."""
    poses, stamps = read_trajectory(path)
    if len(poses) < 2:
        raise DataError(f"{path}: a route needs at least 2 poses, the file has {len(poses)}")
    return poses, np.arange(len(poses)) / RATE if stamps is None else stamps


def resample(route: Route, spacing: float) -> Route:
    """Poses every ``spacing`` metres of travel (positions interpolated, rotations slerped)."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(route.poses[:, :3, 3], axis=0), axis=1))])
    keep = np.concatenate([[True], np.diff(s) > 1e-6])  # stops make s non-increasing
    s, poses, stamps = s[keep], route.poses[keep], route.stamps[keep]
    samples = np.arange(0.0, s[-1], spacing)
    out = np.tile(np.eye(4), (len(samples), 1, 1))
    out[:, :3, :3] = Slerp(s, Rotation.from_matrix(poses[:, :3, :3]))(samples).as_matrix()
    out[:, :3, 3] = np.column_stack([np.interp(samples, s, poses[:, k, 3]) for k in range(3)])
    return Route(route.name, out, np.interp(samples, s, stamps))
