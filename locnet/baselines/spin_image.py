"""Spin Image (Johnson and Hebert 1999) used as a global descriptor centred at the sensor (as the paper did).

Simplification of PCL's local spin image: the basis point is the sensor origin and the spin axis its z axis,
so each point maps to (alpha, beta) = (horizontal distance, height) and the descriptor is the normalised
2-D histogram of those over [0, max_radius) x [min_height, max_height). Yaw-invariant by construction.
"""

from __future__ import annotations

import numpy as np

RADIAL_BINS = 20
HEIGHT_BINS = 10
MAX_RADIUS = 60.0  # metres
HEIGHT_RANGE = (-3.0, 5.0)  # metres relative to the sensor


def spin_image(points: np.ndarray, radial_bins: int = RADIAL_BINS, height_bins: int = HEIGHT_BINS) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    alpha = np.hypot(points[:, 0], points[:, 1])
    counts, _, _ = np.histogram2d(alpha, points[:, 2], bins=(radial_bins, height_bins),
                                  range=((0.0, MAX_RADIUS), HEIGHT_RANGE))  # fmt: skip
    return (counts.ravel() / max(len(points), 1)).astype(np.float32)
