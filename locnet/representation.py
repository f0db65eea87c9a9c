"""The rotation-invariant ring-histogram image of Sec. III-A.

Per ring, the 2D (x, y) distances between azimuth-consecutive points are binned into ``b`` buckets over
[d_min, d_max) and normalised by the ring's point count; rings are stacked top (ring 0) to bottom into an
N x b float32 image. The ring is closed (its first point pairs with its last), so every point contributes one
distance and the histogram does not depend on where the azimuth sort starts: a yaw rotation of the scan
leaves the image unchanged up to the per-point azimuth jitter of the sensor.

Rows are rings as the paper has them (``ring_rows="beam"``: row k is ring k), or elevation bins
(``ring_rows="elevation"``): each ring goes to the row of its mean elevation in the scan, so that a VLP-16's 16
rings spread over the rows an HDL-64's rings of the same angles fill, instead of filling the top 16 rows.
"""

from __future__ import annotations

import numba
import numpy as np

from locnet.azimuth import diamond
from locnet.config import RepresentationConfig
from locnet.errors import InputError

MAX_RINGS = 32767  # the ring ids are held as int16


def ring_histograms(
    points: np.ndarray, ring: np.ndarray | None, config: RepresentationConfig | None = None
) -> np.ndarray:
    """(N, b) float32 image of a scan given its points (M, 3) and ring ids (M,)."""
    config = config or RepresentationConfig()
    if ring is None:
        raise InputError("no ring ids; LocNet needs the ring of every point")
    points = np.asarray(points)
    ring = np.asarray(ring)
    if points.ndim != 2 or points.shape[1] < 3 or ring.shape != (points.shape[0],):
        raise InputError(f"ring histograms need points (M, 3) and ring (M,), got {points.shape} and {ring.shape}")
    # Compiled passes over the points (numba): in NumPy the image took about a dozen passes over ~120k points.
    # float32 halves the memory traffic; its resolution at 100 m (~8 um) is far below the 5 mm buckets.
    # The z threshold in the points' own type, as NumPy compares an array with a Python float.
    z_min = points.dtype.type(config.z_min) if np.issubdtype(points.dtype, np.floating) else float(config.z_min)
    by_elevation = config.ring_rows == "elevation"
    # By elevation every ring of the scan counts (an OS1-128's 128 as well); by beam, rings >= N are dropped.
    n_rings = int(ring.max(initial=-1)) + 1 if by_elevation else config.rings
    if n_rings > MAX_RINGS:
        raise InputError(f"ring ids up to {n_rings - 1}; at most {MAX_RINGS - 1} are supported")
    x, y, keys, rings, slopes = _sort_keys(points, ring, z_min, n_rings, by_elevation)
    # Sort by (ring, azimuth): the pseudo-azimuth spans [0, 4), so rings spaced by 8 never interleave. Loaders
    # deliver points in scan order (rings in turn, azimuth monotonic within each), and NumPy's stable sort
    # (timsort) exploits those runs: ~10x cheaper than on shuffled points.
    order = np.argsort(keys, kind="stable")
    scale = np.float32(config.buckets / (config.d_max - config.d_min))
    counts, sizes = _histograms(x, y, rings, order, n_rings, config.buckets, np.float32(config.d_min), scale)
    if by_elevation:
        return _rows_by_elevation(counts, sizes, slopes, config)
    return (counts / np.maximum(sizes, 1)[:, None]).astype(np.float32)


def _rows_by_elevation(counts: np.ndarray, sizes: np.ndarray, slopes: np.ndarray, config: RepresentationConfig):
    """The rings' histograms on rows of equal elevation steps: a ring's mean elevation (from its points' mean
    z / horizontal range) picks its row, rings sharing a row are pooled, and a row no ring falls in takes the
    nearest ring within ``elevation_fill_deg`` of its centre, so that a sparse sensor's rows have no gaps."""
    rows = config.rings
    image = np.zeros((rows, config.buckets), np.float32)
    present = np.flatnonzero(sizes)
    if present.size == 0:
        return image
    top = config.elevation_top_deg
    step = (top - config.elevation_bottom_deg) / rows
    elevation = np.degrees(np.arctan(slopes[present] / sizes[present]))
    row = np.floor((top - elevation) / step).astype(np.int64)
    inside = (row >= 0) & (row < rows)
    pooled, pooled_sizes = np.zeros((rows, config.buckets)), np.zeros(rows)
    np.add.at(pooled, row[inside], counts[present[inside]])
    np.add.at(pooled_sizes, row[inside], sizes[present[inside]])
    filled = pooled_sizes > 0
    image[filled] = pooled[filled] / pooled_sizes[filled, None]
    gap = np.abs(top - (np.arange(rows) + 0.5) * step - elevation[:, None])  # (present rings, rows)
    nearest = present[gap.argmin(axis=0)]
    fill = ~filled & (gap.min(axis=0) <= config.elevation_fill_deg)
    image[fill] = counts[nearest[fill]] / sizes[nearest[fill], None]
    return image


@numba.njit(cache=True)
def _sort_keys(points, ring, z_min, n_rings, with_slopes):
    """Per point: x, y (float32), the sort key ring * 8 + pseudo-azimuth, and the ring, where dropped points (below
    ``z_min``, or a ring outside the image) go to the discard ring ``n_rings``; with ``with_slopes`` also each
    ring's sum of z / horizontal range over its kept points (the tangent of their elevation)."""
    m = len(points)
    x, y = np.empty(m, np.float32), np.empty(m, np.float32)
    keys, rings = np.empty(m, np.float64), np.empty(m, np.int16)  # int16: less memory traffic; rings < 32768
    slopes = np.zeros(n_rings + 1)
    for i in range(m):
        r = np.int64(ring[i])
        if not (points[i, 2] >= z_min and 0 <= r < n_rings):
            r = n_rings
        x[i], y[i], rings[i] = np.float32(points[i, 0]), np.float32(points[i, 1]), r
        keys[i] = r * 8.0 + diamond(x[i], y[i])
        if with_slopes:
            horizontal = np.sqrt(np.float64(points[i, 0]) ** 2 + np.float64(points[i, 1]) ** 2)
            if horizontal > 0:
                slopes[r] += points[i, 2] / horizontal
    return x, y, keys, rings, slopes[:n_rings]


@numba.njit(cache=True)
def _histograms(x, y, rings, order, n_rings, buckets, d_min, scale):
    """Each ring's closed chain of azimuth-consecutive points (its first point pairs with its last): the 2D
    distances binned into ``buckets`` over [d_min, d_min + buckets / scale), as counts (n_rings, buckets), and
    each ring's point count (n_rings,), distances outside the buckets included. ``order`` sorts the points by
    ring, then azimuth; the discard ring ``n_rings`` comes last."""
    sizes = np.zeros((4, n_rings + 1), np.int64)  # four interleaved counts: no chain of increments of one cell
    for k in range(len(rings)):
        sizes[k & 3, rings[k]] += 1
    sizes = sizes.sum(axis=0)
    # One row per ring, whose first and last columns collect the distances below and above the buckets.
    width = buckets + 2
    counts = np.zeros(n_rings * width, np.int64)
    below, above = np.float32(-1.0), np.float32(buckets)
    start = 0
    for r in range(n_rings):
        end = start + sizes[r]
        if end > start:
            row = r * width + 1
            previous_x, previous_y = x[order[end - 1]], y[order[end - 1]]
            for k in range(start, end):
                point_x, point_y = x[order[k]], y[order[k]]
                dx, dy = point_x - previous_x, point_y - previous_y
                bucket = np.floor((np.sqrt(dx * dx + dy * dy) - d_min) * scale)
                if bucket < below:
                    bucket = below
                if bucket > above:
                    bucket = above
                counts[row + np.int64(bucket)] += 1
                previous_x, previous_y = point_x, point_y
        start = end
    return counts.reshape(n_rings, width)[:, 1:-1].copy(), sizes[:n_rings].copy()
