"""The training set: ring-histogram images of scans with their ground-truth positions, gathered from caches.

A cache (.npz, one per drive log) holds ``images`` (n, N, b) float32, ``positions`` (n, 3) in its world's frame,
``stamps`` (n,) and ``world``, the name of the world the positions live in (logs of the same world share it, e.g.
two sessions of one route, so their scans pair up). ``slam.representation_cache`` writes them from drive logs.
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

    @classmethod
    def load(cls, caches: list[Path]) -> TrainingSet:
        parts = [np.load(path) for path in caches]
        return cls(
            images=np.concatenate([p["images"] for p in parts]),
            positions=np.concatenate([p["positions"] for p in parts]),
            stamps=np.concatenate([p["stamps"] for p in parts]),
            worlds=np.concatenate([np.full(len(p["stamps"]), str(p["world"])) for p in parts]),
            logs=np.concatenate([np.full(len(p["stamps"]), k) for k, p in enumerate(parts)]),
        )

    def __len__(self) -> int:
        return len(self.stamps)
