"""Trajectory files as evo reads them: KITTI (12 numbers, row-major 3x4 pose) and TUM (stamp tx ty tz qx qy qz qw)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from slam.atomic import atomic_file
from slam.types import DataError

TrajectoryFormat = Literal["kitti", "tum"]
_COLUMNS = {12: "kitti", 8: "tum"}
_ROTATION_TOLERANCE = 1e-3  # KITTI files round to ~7 digits; real non-rotations are far off


def read_trajectory(path: Path | str) -> tuple[np.ndarray, np.ndarray | None]:
    """Poses (T, 4, 4) and stamps (T,) for TUM files or None for KITTI files; the format is detected."""
    path = Path(path)
    rows, line_numbers = _read_rows(path)
    width = len(rows[0])
    if width not in _COLUMNS:
        raise DataError(
            f"{path}:{line_numbers[0]}: {width} numbers; expected 12 (KITTI 3x4 pose) or 8 (TUM stamp tx ty tz qx qy qz qw)"
        )
    for row, line in zip(rows, line_numbers):
        if len(row) != width:
            raise DataError(f"{path}:{line}: {len(row)} numbers, but the file's first pose line has {width}")
    table = np.array(rows, dtype=np.float64)
    if _COLUMNS[width] == "kitti":
        return _kitti_poses(table, path, line_numbers), None
    return _tum_poses(table, path, line_numbers), table[:, 0].copy()


def read_kitti_poses(path: Path | str) -> np.ndarray:
    poses, stamps = read_trajectory(path)
    if stamps is not None:
        raise DataError(f"{path}: a TUM trajectory where KITTI poses (12 numbers per line) are expected")
    return poses


def write_trajectory(
    path: Path | str, poses: np.ndarray, stamps: np.ndarray | None = None, format: TrajectoryFormat = "kitti"
) -> Path:
    """Write poses (T, 4, 4) as KITTI or TUM (which needs stamps); the file appears whole or not at all."""
    path = Path(path)
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    if format == "kitti":
        table = poses[:, :3, :4].reshape(len(poses), 12)
    elif format == "tum":
        if stamps is None or len(stamps) != len(poses):
            raise ValueError(f"TUM trajectories need one stamp per pose ({len(poses)} poses)")
        quat = Rotation.from_matrix(poses[:, :3, :3]).as_quat()  # scalar-last x y z w, TUM's order
        table = np.column_stack([np.asarray(stamps, dtype=np.float64), poses[:, :3, 3], quat])
    else:
        raise ValueError(f"unknown trajectory format {format!r}; expected kitti or tum")
    with atomic_file(path) as tmp:
        np.savetxt(tmp, table, fmt="%.9g" if format == "kitti" else "%.9f")
    return path


def _read_rows(path: Path) -> tuple[list[list[float]], list[int]]:
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise DataError(f"{path}: no such trajectory file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: cannot read as a text trajectory ({exc})") from None
    rows, line_numbers = [], []
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        try:
            row = [float(v) for v in line.replace(",", " ").split()]
        except ValueError:
            raise DataError(f"{path}:{number}: not a line of numbers: {line[:60]!r}") from None
        if not np.all(np.isfinite(row)):
            raise DataError(f"{path}:{number}: NaN or infinite value")
        rows.append(row)
        line_numbers.append(number)
    if not rows:
        raise DataError(f"{path}: no poses in the file")
    return rows, line_numbers


def _kitti_poses(table: np.ndarray, path: Path, line_numbers: list[int]) -> np.ndarray:
    poses = np.tile(np.eye(4), (len(table), 1, 1))
    poses[:, :3, :4] = table.reshape(-1, 3, 4)
    R = poses[:, :3, :3]
    error = np.abs(R @ np.swapaxes(R, 1, 2) - np.eye(3)).max(axis=(1, 2))
    bad = np.flatnonzero((error > _ROTATION_TOLERANCE) | (np.linalg.det(R) < 0))
    if len(bad):
        raise DataError(f"{path}:{line_numbers[bad[0]]}: the 3x3 part is not a rotation matrix")
    return poses


def _tum_poses(table: np.ndarray, path: Path, line_numbers: list[int]) -> np.ndarray:
    quat = table[:, 4:8]
    norm = np.linalg.norm(quat, axis=1)
    bad = np.flatnonzero(norm < 1e-6)
    if len(bad):
        raise DataError(f"{path}:{line_numbers[bad[0]]}: zero quaternion")
    poses = np.tile(np.eye(4), (len(table), 1, 1))
    poses[:, :3, :3] = Rotation.from_quat(quat / norm[:, None]).as_matrix()
    poses[:, :3, 3] = table[:, 1:4]
    return poses
