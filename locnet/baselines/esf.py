"""Ensemble of Shape Functions (Wohlkinger and Vincze 2011) over the whole scan, as a global descriptor.

Simplified from PCL's ESF: random point triplets give the D2 (pair distance), A3 (angle at the middle point)
and D3 (sqrt of the triangle area) shape functions, each a normalised 64-bin histogram; PCL's split of each
function by voxel occupancy (in / out / mixed) and the D2 ratio are left out. Sampling uses a fixed seed so the
descriptor of a scan is deterministic. Distances are invariant to any rigid motion of the scan.
"""

from __future__ import annotations

import numpy as np

BINS = 64
SAMPLES = 20000
MAX_DISTANCE = 80.0  # metres: D2 range; D3 uses sqrt of half of its square


def esf(points: np.ndarray, samples: int = SAMPLES, bins: int = BINS, seed: int = 0) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)[:, :3]
    rng = np.random.default_rng(seed)
    a, b, c = (points[rng.integers(0, len(points), samples)] for _ in range(3))
    ab, cb = a - b, c - b
    d2 = np.linalg.norm(ab, axis=1)
    cosine = np.einsum("ij,ij->i", ab, cb) / np.maximum(d2 * np.linalg.norm(cb, axis=1), 1e-9)
    a3 = np.arccos(np.clip(cosine, -1.0, 1.0))
    d3 = np.sqrt(0.5 * np.linalg.norm(np.cross(ab, cb), axis=1))
    hists = [
        np.histogram(d2, bins, (0.0, MAX_DISTANCE))[0],
        np.histogram(a3, bins, (0.0, np.pi))[0],
        np.histogram(d3, bins, (0.0, MAX_DISTANCE / np.sqrt(2.0)))[0],
    ]
    return (np.concatenate(hists) / samples).astype(np.float32)
