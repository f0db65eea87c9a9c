"""The loaders, in detection order, and auto-detection by path."""

from __future__ import annotations

from pathlib import Path

from slam.config import DataConfig
from slam.datasets import folder, kitti, rosbag
from slam.datasets.base import DriveLog, LoaderSpec
from slam.types import DataError

# Most specific first: a KITTI sequence is also a folder of .bin scans.
LOADERS: dict[str, LoaderSpec] = {spec.name: spec for spec in (kitti.SPEC, rosbag.SPEC, folder.SPEC)}


def detect_format(path: Path) -> str:
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: no such file or folder")
    for name, spec in LOADERS.items():
        if spec.detect(path):
            return name
    raise DataError(
        f"{path}: not a drive log this tool can read (known formats: {', '.join(LOADERS)}; "
        "expected a KITTI sequence, a folder of .bin/.pcd/.ply/.npy scans, or a ROS1/ROS2/MCAP bag)"
    )


def open_drive_log(
    path: Path | str, config: DataConfig | None = None, format: str | None = None, sequence: str | None = None
) -> DriveLog:
    """Open ``path`` with the named loader, or the first whose detector accepts it."""
    path = Path(path)
    config = config or DataConfig()
    name = format or detect_format(path)
    if name not in LOADERS:
        raise DataError(f"unknown format {name!r}; known: {', '.join(LOADERS)}")
    return LOADERS[name].open(path, config=config, sequence=sequence)
