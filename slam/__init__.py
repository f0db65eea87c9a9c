"""locnet-slam: LiDAR SLAM and global localization built on LocNet fingerprints."""

__version__ = "0.1.0"
