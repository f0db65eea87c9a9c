"""A plain folder of scans (.bin/.pcd/.ply/.npy, sorted by name) with optional poses.txt / poses.tum and times.txt."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d

from slam.config import DataConfig
from slam.datasets.base import LoaderSpec
from slam.datasets.scans import TIME_FIELDS, make_frame, read_bin, read_stamps, relative_times
from slam.trajectory_io import read_trajectory
from slam.types import DataError, Frame

SCAN_SUFFIXES = (".bin", ".pcd", ".ply", ".npy")
POSES_FILES = ("poses.txt", "poses.tum")


def scan_files(folder: Path) -> list[Path]:
    return sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in SCAN_SUFFIXES and p.is_file())


class ScanFolder:
    format = "folder"

    def __init__(self, folder: Path, config: DataConfig):
        self.path = Path(folder)
        self.config = config
        self.scan_paths = scan_files(self.path)
        if not self.scan_paths:
            raise DataError(f"{self.path}: no {'/'.join(SCAN_SUFFIXES)} scans")
        self.gt_poses, pose_stamps = None, None
        for name in POSES_FILES:
            if (self.path / name).is_file():
                self.gt_poses, pose_stamps = read_trajectory(self.path / name)
                self._check_length(len(self.gt_poses), self.path / name, "poses")
                break
        if (self.path / "times.txt").is_file():
            self.stamps = read_stamps(self.path / "times.txt")
            self._check_length(len(self.stamps), self.path / "times.txt", "timestamps")
        elif pose_stamps is not None:
            self.stamps = pose_stamps
        else:
            self.stamps = np.arange(len(self.scan_paths)) * config.frame_period

    def _check_length(self, length: int, path: Path, what: str) -> None:
        if length != len(self.scan_paths):
            raise DataError(f"{path}: {length} {what} for {len(self.scan_paths)} scans in {self.path}")

    def __len__(self) -> int:
        return len(self.scan_paths)

    def __getitem__(self, index: int) -> Frame:
        scan_path = self.scan_paths[index]
        source = f"{scan_path} (frame {index})"
        stamp = float(self.stamps[index])
        points, intensity, ring, times = read_scan_file(scan_path)
        times = None if times is None else relative_times(times, stamp)
        return make_frame(
            points, stamp, self.config, source, intensity=intensity, ring=ring, times=times, foreign_rings=True
        )


def read_scan_file(path: Path) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """points (N, 3), intensity, ring and time (raw field values) of one scan file; absent fields are None."""
    suffix = path.suffix.lower()
    if suffix == ".bin":
        raw = read_bin(path)
        return raw[:, :3], raw[:, 3], None, None
    if suffix == ".npy":
        return _read_npy(path)
    return _read_open3d(path)


def _read_npy(path: Path):
    try:
        array = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise DataError(f"{path}: not a readable .npy array ({exc})") from None
    if array.dtype.names:  # structured: named fields like a PointCloud2
        names = array.dtype.names
        if not {"x", "y", "z"} <= set(names):
            raise DataError(f"{path}: structured array without x, y, z fields (has {', '.join(names)})")
        array = array.reshape(-1)
        points = np.column_stack([array[c].astype(np.float64) for c in "xyz"])
        field = lambda *options: next((array[n] for n in options if n in names), None)  # noqa: E731
        return points, field("intensity", "reflectance"), field("ring"), field(*TIME_FIELDS)
    if array.ndim != 2 or array.shape[1] < 3 or not np.issubdtype(array.dtype, np.number):
        raise DataError(
            f"{path}: expected an (N, 3) or (N, 4) numeric array (x, y, z[, intensity]), got {array.shape} {array.dtype}"
        )
    return array[:, :3], (array[:, 3] if array.shape[1] > 3 else None), None, None


def _read_open3d(path: Path):
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        cloud = o3d.t.io.read_point_cloud(str(path))
    attributes = cloud.point
    if "positions" not in attributes:
        return np.zeros((0, 3)), None, None, None  # unreadable or empty: make_frame names it an empty scan
    field = lambda *options: next((attributes[n].numpy().reshape(-1) for n in options if n in attributes), None)  # noqa: E731
    return attributes.positions.numpy(), field("intensity", "intensities"), field("ring"), field(*TIME_FIELDS)


def detect(path: Path) -> bool:
    path = Path(path)
    return path.is_dir() and any(p.suffix.lower() in SCAN_SUFFIXES for p in path.iterdir())


def open_folder(path: Path, config: DataConfig, sequence: str | None = None) -> ScanFolder:
    return ScanFolder(path, config)


SPEC = LoaderSpec(
    "folder", "a folder of .bin/.pcd/.ply/.npy scans (+ poses.txt or poses.tum, times.txt)", detect, open_folder
)
