"""Drive-log loaders behind an explicit registry; ``open_drive_log(path)`` auto-detects the format."""

from slam.datasets.base import DriveLog, FrameRange
from slam.datasets.registry import LOADERS, open_drive_log

__all__ = ["DriveLog", "FrameRange", "LOADERS", "open_drive_log"]
