"""The training set: ring-histogram images of scans with their ground-truth positions, gathered from caches.

A cache (.npz, one per drive log) holds ``images`` (n, N, b) float32, ``positions`` (n, 3) in its world's frame,
``stamps`` (n,) and ``world``, the name of the world the positions live in (logs of the same world share it, e.g.
two sessions of one route, so their scans pair up), and ``polar`` (n, rings, sectors), the Scan Context grids
LocNet++ reads. ``slam.representation_cache`` writes them from drive logs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class TrainingSet:
    images: np.ndarray  # (n, N, b) float32
    positions: np.ndarray  # (n, 3)
    stamps: np.ndarray  # (n,)
    worlds: np.ndarray  # (n,) world name per scan
    logs: np.ndarray  # (n,) index of the cache each scan came from
    polar: np.ndarray | None = None  # (n, rings, sectors) float32 Scan Context grids; None when a cache lacks them

    @classmethod
    def load(cls, caches: list[Path]) -> TrainingSet:
        parts = [np.load(path) for path in caches]
        return cls(
            images=np.concatenate([p["images"] for p in parts]),
            positions=np.concatenate([p["positions"] for p in parts]),
            stamps=np.concatenate([p["stamps"] for p in parts]),
            worlds=np.concatenate([np.full(len(p["stamps"]), str(p["world"])) for p in parts]),
            logs=np.concatenate([np.full(len(p["stamps"]), k) for k, p in enumerate(parts)]),
            polar=np.concatenate([p["polar"] for p in parts]) if all("polar" in p for p in parts) else None,
        )

    def __len__(self) -> int:
        return len(self.stamps)
