"""Fast Histogram (Röhling, Mack, Schulz 2015): a normalised 1-D histogram of the point ranges.

The paper uses b = 80 buckets for both Fast Histogram and LocNet. Ranges are binned over [0, max_range);
farther points are dropped. The histogram ignores the azimuth, so it is invariant to yaw.
"""

from __future__ import annotations

import numpy as np

BUCKETS = 80
MAX_RANGE = 80.0  # metres; HDL-64 returns beyond this are sparse


def fast_histogram(points: np.ndarray, buckets: int = BUCKETS, max_range: float = MAX_RANGE) -> np.ndarray:
    ranges = np.linalg.norm(np.asarray(points, dtype=np.float64)[:, :3], axis=1)
    counts, _ = np.histogram(ranges, bins=buckets, range=(0.0, max_range))
    return (counts / max(len(ranges), 1)).astype(np.float32)
