"""The pseudo-azimuth both scan representations sort and bin points by."""

from __future__ import annotations

import numba
import numpy as np


def pseudo_azimuth(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """An increasing function of the azimuth ``atan2(y, x) mod 2 pi`` onto [0, 4] (the "diamond angle":
    ``y / (|x| + |y|)`` per half-plane): sorting or binning by it is sorting or binning by azimuth, at a fraction
    of arctan2's cost. ``x``, ``y``: arrays or scalars of one float type, which the result keeps; compiled code
    calls ``diamond`` itself."""
    return diamond(x, y)


@numba.vectorize(["float32(float32, float32)", "float64(float64, float64)"], cache=True)
def diamond(x, y):
    manhattan = abs(x) + abs(y)
    ratio = y / manhattan if manhattan > 0 else y  # (-1, 1]: the origin maps to 0
    angle = ratio if x >= 0 else 2 - ratio  # [-1, 3)
    return angle + 4 if angle < 0 else angle
