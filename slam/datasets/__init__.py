"""Drive-log loaders behind an explicit registry; ``open_drive_log(path)`` auto-detects the format."""

from slam.datasets.base import DriveLog, FrameRange

__all__ = ["DriveLog", "FrameRange", "LOADERS", "open_drive_log"]


def __getattr__(name: str):
    # The registry imports every loader and what they read with (Open3D, rosbags, SciPy's signal tools: ~1.3 s), so
    # it loads on first use: `locnet-slam --help` and the modules that only need a FrameRange do without it.
    if name in ("LOADERS", "open_drive_log"):
        from slam.datasets import registry

        return getattr(registry, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
