"""Helpers every loader shares: reading scan files, cleaning points into a Frame, timestamps, skipping bad frames."""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from slam.config import DataConfig
from slam.datasets.base import DriveLog
from slam.datasets.rings import normalize_rings, recover_rings
from slam.types import DataError, Frame

logger = logging.getLogger("slam.datasets")

TIME_FIELDS = ("time", "t", "timestamp", "times", "offset_time")


class BadFrameError(DataError):
    """One frame is unusable (too few valid points); ``iter_frames`` may skip it when configured to."""


def read_bin(path: Path) -> np.ndarray:
    """A KITTI .bin scan as (N, 4) float32 x, y, z, reflectance."""
    size = path.stat().st_size
    if size % 16:
        raise DataError(f"{path}: {size} bytes is not a multiple of 16 (float32 x, y, z, reflectance); truncated file?")
    return np.fromfile(path, dtype=np.float32).reshape(-1, 4)


def make_frame(
    points: np.ndarray,
    stamp: float,
    config: DataConfig,
    source: str,
    intensity: np.ndarray | None = None,
    ring: np.ndarray | None = None,
    times: np.ndarray | None = None,
    foreign_rings: bool = False,
) -> Frame:
    """Drop non-finite points and those outside [min_range, max_range]; recover rings when none are given.

    All arrays are per raw point; raises BadFrameError when fewer than ``config.min_points`` remain.
    ``foreign_rings``: the ring field comes from another tool and is renumbered so that 0 is the top beam.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    for name, values in (("intensity", intensity), ("ring", ring), ("time", times)):
        if values is not None and len(values) != len(points):
            raise DataError(f"{source}: {len(values)} {name} values for {len(points)} points")
    with np.errstate(invalid="ignore", over="ignore"):  # non-finite points fail the range test anyway
        squared = np.einsum("ij,ij->i", points, points)
        finite = np.isfinite(squared)  # NaN / inf coordinates make the sum so (so do absurd ones > 1e154 m)
        keep = finite & (squared >= config.min_range**2) & (squared <= config.max_range**2)
    n_valid = int(np.count_nonzero(keep))
    if n_valid < config.min_points:
        raise BadFrameError(f"{source}: {_why_too_few(points, finite, squared, n_valid, config)}")
    kept = np.flatnonzero(keep)  # indices: take() is ~10x faster than a boolean mask on (N, 3) rows
    frame = Frame(
        points=points.take(kept, axis=0),
        stamp=float(stamp),
        intensity=None if intensity is None else np.asarray(intensity).take(kept).astype(np.float32, copy=False),
        ring=None if ring is None else np.asarray(ring).take(kept).astype(np.int16, copy=False),
        times=None if times is None else np.asarray(times).take(kept).astype(np.float64, copy=False),
        source=source,
    )
    if frame.ring is None:
        frame.ring, _ = recover_rings(frame.points)
    elif foreign_rings:
        frame.ring = normalize_rings(frame.points, frame.ring)
    return frame


def _why_too_few(points, finite, squared_distance, n_valid, config: DataConfig) -> str:
    if len(points) == 0:
        return "empty scan (no points)"
    if not finite.any():
        return f"all {len(points)} points are NaN or infinite"
    if np.all(squared_distance[finite] == 0):
        return f"all {np.count_nonzero(finite)} finite points are at the sensor origin"
    return (
        f"only {n_valid} of {len(points)} points are finite and within {config.min_range}..{config.max_range} m "
        f"(min_points is {config.min_points})"
    )


def relative_times(values: np.ndarray, stamp: float) -> np.ndarray:
    """Per-point time field -> seconds relative to the scan stamp (integer fields are nanoseconds)."""
    values = np.asarray(values)
    seconds = values.astype(np.float64) * (1e-9 if np.issubdtype(values.dtype, np.integer) else 1.0)
    if len(seconds) and np.nanmedian(np.abs(seconds)) > 1e6:  # absolute epoch times
        seconds = seconds - (stamp if stamp > 1e6 else np.nanmin(seconds))
    return seconds


def read_stamps(path: Path) -> np.ndarray:
    """A times.txt (one stamp per line, seconds); stamps must strictly increase."""
    stamps = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        try:
            value = float(text.split()[0])
        except ValueError:
            raise DataError(f"{path}:{number}: not a timestamp: {text[:40]!r}") from None
        if not np.isfinite(value):
            raise DataError(f"{path}:{number}: NaN or infinite timestamp")
        if stamps and value <= stamps[-1][0]:
            kind = "duplicate" if value == stamps[-1][0] else "decreasing"
            raise DataError(
                f"{path}:{number}: {kind} timestamp {value!r} (line {stamps[-1][1]} has {stamps[-1][0]!r}); "
                "stamps must strictly increase"
            )
        stamps.append((value, number))
    if not stamps:
        raise DataError(f"{path}: no timestamps in the file")
    return np.array([s for s, _ in stamps])


def iter_frames(
    drive_log: DriveLog,
    on_bad_frame: str = "error",
    indices: np.ndarray | None = None,
    on_skip: Callable[[int, DataError], None] | None = None,
) -> Iterator[tuple[int, Frame]]:
    """``(index, frame)`` over a drive log; with ``on_bad_frame='skip'`` unusable frames are logged and left out.

    Any DataError while reading one frame (too few points, a truncated scan file, a corrupt fields file) is
    that frame's problem: the log itself was checked when it was opened."""
    for index in range(len(drive_log)) if indices is None else indices:
        try:
            frame = drive_log[int(index)]
        except DataError as exc:
            if on_bad_frame != "skip":
                raise
            (on_skip or (lambda i, e: logger.warning("skipping frame %d: %s", i, e)))(int(index), exc)
            continue
        yield int(index), frame
