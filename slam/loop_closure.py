"""Loop candidates: nearest keyframe fingerprints, excluding the keyframes just driven past.

A keyframe is a candidate for the query only when at least ``exclude_recent_distance`` metres of
odometry travel separate them: consecutive keyframes look alike without being a revisit. Candidates
are the ``top_k`` nearest fingerprints (kd-tree, ``locnet.index.FingerprintIndex``) whose distance is
below the threshold: ``LoopConfig.max_fingerprint_distance``, else the fingerprinter's calibrated
``suggested_threshold``, else none (top-k only, geometry alone decides).
"""

from __future__ import annotations

import numpy as np

from locnet.index import FingerprintIndex
from slam.config import LoopConfig
from slam.types import LoopCandidate


class LoopDetector:
    def __init__(self, config: LoopConfig, suggested_threshold: float | None = None):
        self.config = config
        threshold = (
            config.max_fingerprint_distance if config.max_fingerprint_distance is not None else suggested_threshold
        )
        self.threshold = np.inf if threshold is None else float(threshold)
        self._fingerprints: list[np.ndarray] = []
        self._travelled: list[float] = []
        self._index: FingerprintIndex | None = None

    def __len__(self) -> int:
        return len(self._fingerprints)

    def add(self, fingerprint: np.ndarray, travelled: float) -> list[LoopCandidate]:
        """Candidates for the new keyframe (id = its insertion order), then remember it."""
        query = len(self._fingerprints)
        # Travel only grows, so the eligible keyframes are a prefix of the list.
        eligible = int(np.searchsorted(self._travelled, travelled - self.config.exclude_recent_distance, side="right"))
        candidates = []
        if eligible:
            if self._index is None or len(self._index) != eligible:  # rebuilt only when the prefix grew
                self._index = FingerprintIndex(np.stack(self._fingerprints[:eligible]))
            distances, matches = self._index.query(fingerprint, k=self.config.top_k)
            candidates = [
                LoopCandidate(query, int(match), float(distance))
                for distance, match in zip(np.atleast_1d(distances), np.atleast_1d(matches))
                if distance <= self.threshold
            ]
        self._fingerprints.append(np.asarray(fingerprint, dtype=np.float32))
        self._travelled.append(float(travelled))
        return candidates
