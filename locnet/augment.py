"""Domain randomization of a scan's points before its representation: what a real fleet varies.

Range noise, random point dropout, whole rings dropped, a missing azimuth sector (an occluder next to the
sensor), small pitch and roll, a mount-height shift and a random heading. Every draw comes from the
caller's generator, so a seeded cache rebuild gives the same training set.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from locnet.config import AugmentConfig


def augment_scan(
    points: np.ndarray, ring: np.ndarray, config: AugmentConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """(points (M', 3), ring (M',)): a changed copy of the scan (sensor frame, ring ids follow their points)."""
    points = np.asarray(points, dtype=np.float64)[:, :3]
    ring = np.asarray(ring)
    keep = rng.random(len(points)) >= rng.uniform(0.0, config.point_dropout)
    rings = np.unique(ring)
    keep &= ~np.isin(ring, rings[rng.random(len(rings)) < config.ring_dropout])
    if rng.random() < config.sector_probability:
        start, width = rng.uniform(0.0, 2 * np.pi), np.radians(rng.uniform(0.0, config.sector_max_deg))
        keep &= np.mod(np.arctan2(points[:, 1], points[:, 0]) - start, 2 * np.pi) >= width
    points, ring = points[keep], ring[keep]
    distance = np.linalg.norm(points, axis=1, keepdims=True)
    noisy = np.maximum(distance + rng.normal(0.0, config.range_noise, distance.shape), 0.05)
    points = points * (noisy / np.maximum(distance, 1e-9))
    tilt = rng.uniform(-config.tilt_deg, config.tilt_deg, 2)
    yaw = rng.uniform(0.0, 360.0) if config.random_yaw else 0.0
    points = Rotation.from_euler("xyz", [tilt[0], tilt[1], yaw], degrees=True).apply(points)
    points[:, 2] += rng.uniform(-config.height_shift, config.height_shift)
    return points, ring
