"""Explicit loader registry and auto-detection by path."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from slam.config import DataConfig
from slam.datasets.base import DriveLog
from slam.types import DataError


@dataclass(frozen=True)
class LoaderSpec:
    name: str
    description: str
    detect: Callable[[Path], bool]
    open: Callable[..., DriveLog]  # open(path, config: DataConfig, sequence: str | None) -> DriveLog


def _specs() -> dict[str, LoaderSpec]:
    # Imported here so that `slam.datasets` stays cheap to import and loaders may import the registry's types.
    from slam.datasets import folder, kitti, rosbag

    return {spec.name: spec for spec in (kitti.SPEC, rosbag.SPEC, folder.SPEC)}


class _Loaders(dict):
    """Lazily filled, ordered by detection priority (most specific first)."""

    def _fill(self):
        if not super().__len__():
            self.update(_specs())

    def __getitem__(self, key):
        self._fill()
        return super().__getitem__(key)

    def __iter__(self):
        self._fill()
        return super().__iter__()

    def items(self):
        self._fill()
        return super().items()

    def keys(self):
        self._fill()
        return super().keys()

    def __len__(self):
        self._fill()
        return super().__len__()

    def __contains__(self, key):
        self._fill()
        return super().__contains__(key)


LOADERS: dict[str, LoaderSpec] = _Loaders()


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
