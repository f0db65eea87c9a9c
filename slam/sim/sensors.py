"""Spinning LiDAR profiles: beam layout, sweep timing and the measurement model (noise, dropout, intensity).

Scan order mimics KITTI's ``.bin`` files (checked on sequence 00, frame 0): ring-major from the top beam
down, and within a ring by increasing azimuth ``atan2(y, x)`` starting straight ahead (0 -> pi -> -pi -> 0).
Per-point time follows that order over one rotation period, so a moving sensor produces the same motion
distortion a real one does.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class SensorProfile:
    name: str
    elevations_deg: tuple[float, ...]  # top beam first (ring 0)
    azimuth_steps: int
    max_range: float
    min_range: float = 0.9
    period: float = 0.1  # seconds per rotation (10 Hz)
    range_noise: float = (
        0.01  # metres, 1 sigma (1 cm fits KITTI's ring histograms better than 2 cm: tools/bench_sim.py)
    )
    dropout: float = 0.02  # share of returns lost at random
    faint_dropout: float = 0.25  # extra loss of dark, far returns (scales with (range / max_range)^2 / reflectance)

    @property
    def rings(self) -> int:
        return len(self.elevations_deg)

    @cached_property
    def beam_directions(self) -> np.ndarray:
        """(rings, azimuth_steps, 3) unit ray directions in the sensor frame."""
        elevation = np.radians(np.asarray(self.elevations_deg))[:, None]
        azimuth = self.azimuths[None, :]
        cos_el = np.cos(elevation)
        return np.stack(
            np.broadcast_arrays(cos_el * np.cos(azimuth), cos_el * np.sin(azimuth), np.sin(elevation)), axis=-1
        ).astype(np.float32)

    @cached_property
    def azimuths(self) -> np.ndarray:
        return np.arange(self.azimuth_steps) * (2.0 * np.pi / self.azimuth_steps)

    @cached_property
    def column_times(self) -> np.ndarray:
        """Seconds since the sweep start at which each azimuth column fires."""
        return np.arange(self.azimuth_steps) * (self.period / self.azimuth_steps)


def _hdl64_elevations() -> tuple[float, ...]:
    # KITTI's HDL-64E: an upper block of 32 lasers at ~1/3 deg spacing and a lower block at ~1/2 deg.
    upper = np.linspace(2.0, -8.33, 32)
    lower = np.linspace(-8.87, -24.87, 32)
    return tuple(np.concatenate([upper, lower]).round(3))


SENSORS: dict[str, SensorProfile] = {
    "hdl64": SensorProfile("hdl64", _hdl64_elevations(), azimuth_steps=2083, max_range=120.0),
    # The HDL-64 spinning at 5 Hz: each sweep spans 0.2 s of motion. A real one then fires twice the columns; the
    # 10 Hz column count is kept so that the representations (ring histograms) see the geometry they were trained on.
    "hdl64-5hz": SensorProfile("hdl64-5hz", _hdl64_elevations(), azimuth_steps=2083, max_range=120.0, period=0.2),
    "vlp16": SensorProfile("vlp16", tuple(np.linspace(15.0, -15.0, 16)), azimuth_steps=1800, max_range=100.0),
    "os1-128": SensorProfile(
        "os1-128", tuple(np.linspace(22.5, -22.5, 128).round(3)), azimuth_steps=1024, max_range=120.0, min_range=0.5
    ),
}


def get_sensor(name: str) -> SensorProfile:
    if name not in SENSORS:
        raise ValueError(f"unknown sensor {name!r}; known: {', '.join(SENSORS)}")
    return SENSORS[name]


def measure(
    sensor: SensorProfile,
    t_hit: np.ndarray,
    cos_incidence: np.ndarray,
    reflectance: np.ndarray,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Turn exact hit distances into measurements: (keep mask, noisy range, intensity in [0, 1]).

    Misses (inf) and hits beyond max range return nothing; dark surfaces far away are lost more often;
    intensity is Lambertian in the incidence angle times the material's reflectance.
    """
    n = t_hit.shape[0]
    hit = np.isfinite(t_hit) & (t_hit < sensor.max_range) & (t_hit > sensor.min_range)
    faint = (
        sensor.faint_dropout
        * (np.minimum(t_hit, sensor.max_range) / sensor.max_range) ** 2
        / np.maximum(reflectance, 0.05)
    )
    keep = hit & (rng.random(n) > sensor.dropout + faint)
    ranges = t_hit + rng.normal(0.0, sensor.range_noise, n).astype(np.float32)
    intensity = np.clip(reflectance * (0.35 + 0.65 * np.abs(cos_incidence)), 0.0, 0.99).astype(np.float32)
    return keep, ranges, intensity
