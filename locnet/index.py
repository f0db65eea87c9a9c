"""Nearest-fingerprint search: the kd-tree K of the prior map (Sec. III-C); faiss as an optional backend."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


class FingerprintIndex:
    def __init__(self, fingerprints: np.ndarray, backend: str = "kdtree"):
        self.fingerprints = np.ascontiguousarray(fingerprints, dtype=np.float32)
        if self.fingerprints.ndim != 2 or len(self.fingerprints) == 0:
            raise ValueError(f"an index needs a non-empty (n, d) array of fingerprints, got {self.fingerprints.shape}")
        self.backend = backend
        if backend == "kdtree":
            self._tree = cKDTree(self.fingerprints)
        elif backend == "faiss":
            try:
                import faiss
            except ImportError:
                raise ImportError("backend 'faiss' needs faiss-cpu: pip install 'locnet-slam[faiss]'") from None
            self._faiss = faiss.IndexFlatL2(self.fingerprints.shape[1])  # exact search, like the kd-tree
            self._faiss.add(self.fingerprints)
        else:
            raise ValueError(f"unknown index backend {backend!r}; known: kdtree, faiss")

    def __len__(self) -> int:
        return len(self.fingerprints)

    def query(self, fingerprints: np.ndarray, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Distances and indices of the k nearest, (m, k) each for (m, d) queries, (k,) for one (d,) query."""
        queries = np.atleast_2d(np.asarray(fingerprints, dtype=np.float32))
        k = min(k, len(self))
        if self.backend == "kdtree":
            distances, indices = self._tree.query(queries, k=k)
            distances, indices = distances.reshape(len(queries), k), indices.reshape(len(queries), k)
        else:
            squared, indices = self._faiss.search(queries, k)
            distances = np.sqrt(np.maximum(squared, 0.0))
        if np.ndim(fingerprints) == 1:
            return distances[0], indices[0]
        return distances, indices

    def query_radius(self, fingerprint: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Distances and indices (nearest first) of all fingerprints within ``radius`` of one query."""
        query = np.asarray(fingerprint, dtype=np.float32)
        if self.backend == "kdtree":
            indices = np.asarray(self._tree.query_ball_point(query, radius), dtype=np.int64)
        else:
            _, squared, indices = self._faiss.range_search(query[None], radius * radius)
            indices = indices.astype(np.int64)
        distances = np.linalg.norm(self.fingerprints[indices] - query, axis=1)
        order = np.argsort(distances, kind="stable")
        return distances[order], indices[order]
