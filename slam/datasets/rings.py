"""Recover the laser ring (beam) of each point when a format does not store it; ring 0 = top beam.

Scans kept in firing order (KITTI .bin) are cut into rings where the azimuth wraps around; scans whose
order is lost (or interleaved, like HDL-32E PCDs) are split by clustering the elevation angles.
"""

from __future__ import annotations

import numpy as np

_MAX_RINGS = 256
# A ring from the azimuth wraps must hold at least this share of the median ring's points; shorter
# pieces come from noise around the wrap azimuth and belong to the ring before them.
_MIN_RING_SHARE = 0.1
_HIST_BIN_DEG = 0.02


def elevation(points: np.ndarray) -> np.ndarray:
    """Elevation angle of each point seen from the sensor origin, radians."""
    return np.arctan2(points[:, 2], np.hypot(points[:, 0], points[:, 1]))


def recover_rings(points: np.ndarray, expected_rings: int | None = None) -> tuple[np.ndarray, int]:
    """Ring index per point (int16, 0 = top beam) and the number of rings found."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0:
        return np.zeros(0, dtype=np.int16), 0
    ring = _rings_from_azimuth_wraps(points, expected_rings)
    if ring is None:
        ring = _rings_from_elevation_clusters(points, expected_rings)
    return ring.astype(np.int16), int(ring.max()) + 1


def normalize_rings(points: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """Renumber a stored ring field so that ring 0 is the top beam (Velodyne drivers count from the bottom)."""
    ring = np.asarray(ring).astype(np.int64)
    if len(ring) == 0:
        return ring.astype(np.int16)
    ids, dense = np.unique(ring, return_inverse=True)
    median_el = _median_per_ring(elevation(points), dense, len(ids))
    rank = np.empty(len(ids), dtype=np.int64)
    rank[np.argsort(-median_el, kind="stable")] = np.arange(len(ids))
    return rank[dense].astype(np.int16)


def _rings_from_azimuth_wraps(points: np.ndarray, expected_rings: int | None) -> np.ndarray | None:
    """Rings of a scan in firing order, or None when the order does not look like one ring after another."""
    azimuth = np.mod(np.arctan2(points[:, 1], points[:, 0]), 2 * np.pi)
    step = np.diff(azimuth)
    # A jump back by more than half a turn starts a new ring; a jump forward undoes a spurious wrap caused by
    # jitter around the wrap azimuth. The running maximum keeps ring ids non-decreasing.
    turns = np.concatenate([[0], np.cumsum((step < -np.pi).astype(np.int64) - (step > np.pi))])
    turns = np.maximum.accumulate(turns)
    _, ring = np.unique(turns, return_inverse=True)
    ring = _merge_short_rings(ring)
    n_rings = int(ring.max()) + 1
    if n_rings < 2 or n_rings > _MAX_RINGS or (expected_rings is not None and n_rings != expected_rings):
        return None
    # Rings of a spinning LiDAR in firing order descend (or ascend) monotonically in elevation.
    median_el = _median_per_ring(elevation(points), ring, n_rings)
    steps = np.diff(median_el)
    if np.all(steps < 0):
        return ring
    if np.all(steps > 0):
        return n_rings - 1 - ring
    return None


def _merge_short_rings(ring: np.ndarray) -> np.ndarray:
    sizes = np.bincount(ring)
    short = sizes < _MIN_RING_SHARE * np.median(sizes)
    short[0] = False  # the first piece has no ring before it to join
    new_id = np.cumsum(~short) - 1
    return new_id[ring]


def _median_per_ring(values: np.ndarray, ring: np.ndarray, n_rings: int) -> np.ndarray:
    order = np.argsort(ring, kind="stable")
    groups = np.split(values[order], np.cumsum(np.bincount(ring, minlength=n_rings))[:-1])
    return np.array([np.median(g) for g in groups])


def _rings_from_elevation_clusters(points: np.ndarray, expected_rings: int | None) -> np.ndarray:
    """Rings as clusters of elevation: histogram peaks refined by 1-D k-means."""
    # Imported here: scipy.signal alone added 0.6 s to every command's start-up, and only scans that lost
    # their firing order come this way.
    from scipy.cluster.vq import kmeans2
    from scipy.ndimage import gaussian_filter1d
    from scipy.signal import find_peaks

    el = np.degrees(elevation(points))
    if np.ptp(el) < _HIST_BIN_DEG:
        return np.zeros(len(el), dtype=np.int64)
    # Margins of empty bins so that the outermost beams form peaks too.
    margin = 10 * _HIST_BIN_DEG
    edges = np.arange(el.min() - margin, el.max() + margin, _HIST_BIN_DEG)
    hist, _ = np.histogram(el, bins=edges)
    density = gaussian_filter1d(hist.astype(float), sigma=2.0)
    centres = 0.5 * (edges[:-1] + edges[1:])
    # Beams of common sensors are >= ~0.3 deg apart; peaks closer than that are one beam's noise.
    peaks, props = find_peaks(density, distance=max(1, int(0.25 / _HIST_BIN_DEG)), height=0)
    peaks = peaks[props["peak_heights"] >= 0.05 * np.median(props["peak_heights"])]
    if expected_rings is not None and len(peaks) > expected_rings:
        peaks = np.sort(peaks[np.argsort(density[peaks])[-expected_rings:]])
    seeds = centres[peaks]
    if len(seeds) < 2:
        return np.zeros(len(el), dtype=np.int64)
    means, labels = kmeans2(el, seeds, iter=10, minit="matrix")
    # Renumber from the top beam down; clusters k-means emptied drop out.
    used = np.unique(labels)
    order = used[np.argsort(-means[used])]
    rank = np.full(len(means), -1, dtype=np.int64)
    rank[order] = np.arange(len(order))
    return rank[labels]
