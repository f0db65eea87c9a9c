"""KITTI odometry layout: ``sequences/XX/{velodyne/*.bin, times.txt, calib.txt, fields/*.npz}`` + ``poses/XX.txt``.

Frames are numbered by their file name, so a sequence folder holding only some scans (gaps in the numbering)
takes the matching lines of the full-sequence poses and times files. ``fields/NNNNNN.npz`` (written by our
simulator) adds ``ring`` (uint8, 0 = top beam) and ``time`` (float32 s relative to the stamp) per raw point.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from slam.config import DataConfig
from slam.datasets.base import LoaderSpec
from slam.datasets.scans import make_frame, read_bin, read_stamps
from slam.trajectory_io import read_kitti_poses
from slam.types import DataError, Frame, inv


def read_calib_tr(path: Path) -> np.ndarray:
    """The ``Tr:`` line of a KITTI calib.txt (LiDAR -> left camera) as a 4x4 transform."""
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        key, _, values = line.partition(":")
        if key.strip() != "Tr":
            continue
        try:
            numbers = np.array([float(v) for v in values.split()])
        except ValueError:
            raise DataError(f"{path}:{number}: the Tr line must hold 12 numbers") from None
        if numbers.shape != (12,):
            raise DataError(f"{path}:{number}: the Tr line has {numbers.size} numbers, expected 12")
        Tr = np.eye(4)
        Tr[:3, :4] = numbers.reshape(3, 4)
        return Tr
    raise DataError(f"{path}: no 'Tr:' line (the LiDAR -> camera calibration)")


def camera_to_lidar_poses(camera_poses: np.ndarray, Tr: np.ndarray) -> np.ndarray:
    """KITTI ground truth (left camera in the first camera frame) -> world_T_lidar."""
    return inv(Tr) @ camera_poses @ Tr


class KittiSequence:
    """One KITTI odometry sequence folder."""

    format = "kitti"

    def __init__(self, sequence_dir: Path, config: DataConfig, poses_path: Path | None = None):
        self.path = Path(sequence_dir)
        self.config = config
        self.scan_paths = sorted((self.path / "velodyne").glob("*.bin"))
        if not self.scan_paths:
            raise DataError(f"{self.path / 'velodyne'}: no .bin scans")
        try:
            self.frame_ids = np.array([int(p.stem) for p in self.scan_paths])
        except ValueError:
            raise DataError(
                f"{self.path / 'velodyne'}: KITTI scans must be named by frame number (000000.bin)"
            ) from None
        self.fields_dir = self.path / "fields"
        times_path = self.path / "times.txt"
        if not times_path.is_file() and poses_path is not None:
            times_path = poses_path.with_name(f"{poses_path.stem}_times.txt")  # how poses/XX_times.txt ships
        if times_path.is_file():
            self.stamps = self._by_frame_id(read_stamps(times_path), times_path, "timestamps")
        else:
            self.stamps = self.frame_ids * config.frame_period
        self.gt_poses = None
        if poses_path is not None and poses_path.is_file():
            calib = self.path / "calib.txt"
            if not calib.is_file():
                raise DataError(f"{calib}: missing; needed to convert {poses_path} (camera poses) to the LiDAR frame")
            camera_poses = self._by_frame_id(read_kitti_poses(poses_path), poses_path, "poses")
            self.gt_poses = camera_to_lidar_poses(camera_poses, read_calib_tr(calib))

    def _by_frame_id(self, values: np.ndarray, path: Path, what: str) -> np.ndarray:
        contiguous = np.array_equal(self.frame_ids, np.arange(len(self.frame_ids)))
        if contiguous and len(values) != len(self.frame_ids):
            raise DataError(f"{path}: {len(values)} {what} for {len(self.frame_ids)} scans in {self.path / 'velodyne'}")
        if self.frame_ids.max() >= len(values):
            raise DataError(
                f"{path}: {len(values)} {what}, but the scans go up to frame {self.frame_ids.max()} ({self.path / 'velodyne'})"
            )
        return values[self.frame_ids]

    def __len__(self) -> int:
        return len(self.scan_paths)

    def __getitem__(self, index: int) -> Frame:
        scan_path = self.scan_paths[index]
        source = f"{scan_path} (frame {index})"
        raw = read_bin(scan_path)
        ring = times = None
        fields_path = self.fields_dir / f"{scan_path.stem}.npz"
        if fields_path.is_file():
            ring, times = self._read_fields(fields_path, len(raw))
        return make_frame(
            raw[:, :3], self.stamps[index], self.config, source, intensity=raw[:, 3], ring=ring, times=times
        )

    @staticmethod
    def _read_fields(path: Path, n_points: int) -> tuple[np.ndarray, np.ndarray | None]:
        try:
            with np.load(path) as fields:
                ring = fields["ring"]
                times = fields["time"] if "time" in fields.files else None
        except (KeyError, ValueError, OSError, EOFError) as exc:
            raise DataError(f"{path}: not a fields file with a 'ring' array ({exc})") from None
        for name, values in (("ring", ring), ("time", times)):
            if values is not None and values.shape != (n_points,):
                raise DataError(f"{path}: {name} has shape {values.shape}, the scan has {n_points} points")
        return ring, times


def _sequences(root: Path) -> list[str]:
    return sorted(p.name for p in (root / "sequences").iterdir() if (p / "velodyne").is_dir())


def detect(path: Path) -> bool:
    path = Path(path)
    return path.is_dir() and ((path / "velodyne").is_dir() or (path / "sequences").is_dir())


def open_kitti(path: Path, config: DataConfig, sequence: str | None = None) -> KittiSequence:
    path = Path(path)
    if (path / "velodyne").is_dir():
        return KittiSequence(path, config, path.parent.parent / "poses" / f"{path.name}.txt")
    if not (path / "sequences").is_dir():
        raise DataError(f"{path}: not a KITTI dataset root (sequences/XX) or sequence folder (velodyne/)")
    available = _sequences(path)
    if sequence is None:
        if len(available) != 1:
            raise DataError(
                f"{path}: holds sequences {', '.join(available) or 'none'}; pick one with --sequence"
                if available
                else f"{path / 'sequences'}: no sequence folder with velodyne/ scans"
            )
        sequence = available[0]
    name = sequence.zfill(2) if sequence.isdigit() else sequence
    if name not in available:
        raise DataError(f"{path}: no sequence {sequence!r}; it has {', '.join(available) or 'none'}")
    return KittiSequence(path / "sequences" / name, config, path / "poses" / f"{name}.txt")


SPEC = LoaderSpec(
    "kitti", "KITTI odometry: sequences/XX/velodyne/*.bin (+ poses/XX.txt, times.txt)", detect, open_kitti
)
