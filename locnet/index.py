"""Nearest-fingerprint search: the kd-tree K of the prior map (Sec. III-C); faiss as an optional backend.

Backends:
  kdtree  scipy cKDTree, exact (the default; no extra dependency)
  faiss   faiss IndexFlatL2, exact brute force
  hnsw    faiss IndexHNSWFlat, approximate: a graph search, for maps of very many keyframes
  auto    with faiss installed: hnsw from ``AUTO_HNSW_MIN`` fingerprints on (``AUTO_HNSW_MIN_RERANKED`` for a re-ranked
          index), below that faiss for fingerprints of more than ``AUTO_EXACT_FAISS_DIM`` values; else kdtree

faiss is the ``faiss`` extra: pip install 'locnet-slam[faiss]'.

A ``Rerank`` index searches the leading values of each fingerprint with its backend and re-ranks a shortlist of
the nearest by a costlier distance over the whole fingerprint (``locnet++rerank``: LocNet++ values, then the Scan
Context grid compared by its column-shift distance).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

BACKENDS = ("kdtree", "faiss", "hnsw", "auto")
FAISS_HINT = "pip install 'locnet-slam[faiss]'"
# ``auto`` picks hnsw from this map size on: below it the exact kd-tree answers within a millisecond and builds
# far faster than the graph (tools/bench_index.py).
AUTO_HNSW_MIN = 200_000
# ... and from this size for a re-ranked index, whose backend fetches a shortlist of 50: the kd-tree's search for
# them took ~0.3 ms at 1e4 keyframes and 7.8 ms at 1e5, hnsw's ~0.05 ms at both (locnet++rerank,
# tools/bench_index.py). Measured at those two sizes only: the millisecond lies between them.
AUTO_HNSW_MIN_RERANKED = 20_000
# ... and below it, exact faiss for long fingerprints: a kd-tree degrades towards a scan of every point as the
# dimension grows (locnet++sc's 192 values at 1e4 keyframes: 4.6 ms a query, exact faiss 0.32 ms; LocNet++'s 32:
# 0.07 ms both; tools/bench_index.py). Measured at those two lengths only: the limit lies between them.
AUTO_EXACT_FAISS_DIM = 64
# HNSW graph degree and beam widths (faiss's names), chosen with tools/bench_index.py on LocNet++ fingerprints:
# efSearch is the smallest of those timed that found the exact nearest keyframe for every query at 1e6.
HNSW_M = 16
HNSW_EF_CONSTRUCTION = 40
HNSW_EF_SEARCH = 64


def _faiss(backend: str):
    try:
        import faiss
    except ImportError:
        raise ImportError(f"index backend {backend!r} needs faiss-cpu: {FAISS_HINT}") from None
    return faiss


def faiss_available() -> bool:
    try:
        _faiss("faiss")
    except ImportError:
        return False
    return True


@dataclass(frozen=True)
class Rerank:
    """The backend indexes a fingerprint's first ``index_dims`` values; the ``shortlist`` nearest by them are ranked
    again by ``distance(query (d,), candidates (n, d)) -> (n,)`` over all d values, and the distances returned are
    those."""

    index_dims: int
    shortlist: int
    distance: Callable[[np.ndarray, np.ndarray], np.ndarray]


class FingerprintIndex:
    def __init__(
        self,
        fingerprints: np.ndarray,
        backend: str = "kdtree",
        hnsw_m: int = HNSW_M,
        ef_construction: int = HNSW_EF_CONSTRUCTION,
        ef_search: int = HNSW_EF_SEARCH,
        rerank: Rerank | None = None,
    ):
        self.fingerprints = np.ascontiguousarray(fingerprints, dtype=np.float32)
        if self.fingerprints.ndim != 2 or len(self.fingerprints) == 0:
            raise ValueError(f"an index needs a non-empty (n, d) array of fingerprints, got {self.fingerprints.shape}")
        self.rerank = rerank
        if rerank is not None:
            if not 0 < rerank.index_dims <= self.fingerprints.shape[1]:
                raise ValueError(
                    f"a re-ranked index needs fingerprints of at least {rerank.index_dims} values, got "
                    f"{self.fingerprints.shape[1]}"
                )
            self._searched = np.ascontiguousarray(self.fingerprints[:, : rerank.index_dims])
        else:
            self._searched = self.fingerprints
        if backend not in BACKENDS:
            raise ValueError(f"unknown index backend {backend!r}; known: {', '.join(BACKENDS)}")
        if backend == "auto":
            backend = "kdtree"
            if faiss_available():
                if len(self._searched) >= (AUTO_HNSW_MIN if rerank is None else AUTO_HNSW_MIN_RERANKED):
                    backend = "hnsw"
                elif self._searched.shape[1] > AUTO_EXACT_FAISS_DIM:
                    backend = "faiss"
        self.backend = backend
        d = self._searched.shape[1]
        if backend == "kdtree":
            from scipy.spatial import cKDTree  # here: the config imports this module, and so every command

            self._tree = cKDTree(self._searched)
        elif backend == "faiss":
            self._faiss = _faiss(backend).IndexFlatL2(d)  # exact search, like the kd-tree
            self._faiss.add(self._searched)
        else:
            self._faiss = _faiss(backend).IndexHNSWFlat(d, hnsw_m)
            self._faiss.hnsw.efConstruction = ef_construction  # read while adding: set before add
            self._faiss.hnsw.efSearch = ef_search  # faiss searches with max(efSearch, k)
            self._faiss.add(self._searched)

    def __len__(self) -> int:
        return len(self.fingerprints)

    def query(self, fingerprints: np.ndarray, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Distances and indices of the k nearest, (m, k) each for (m, d) queries, (k,) for one (d,) query."""
        queries = np.atleast_2d(np.asarray(fingerprints, dtype=np.float32))
        k = min(k, len(self))
        if self.rerank is None:
            distances, indices = self._search(queries, k)
        else:
            distances, indices = self._reranked(queries, k)
        if np.ndim(fingerprints) == 1:
            return distances[0], indices[0]
        return distances, indices

    def _reranked(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        _, shortlists = self._search(
            queries[:, : self.rerank.index_dims], min(max(k, self.rerank.shortlist), len(self))
        )
        distances, indices = np.empty((len(queries), k)), np.empty((len(queries), k), np.int64)
        for row, (query, shortlist) in enumerate(zip(queries, shortlists)):
            rescored = np.asarray(self.rerank.distance(query, self.fingerprints[shortlist]))
            best = np.argsort(rescored, kind="stable")[:k]
            distances[row], indices[row] = rescored[best], shortlist[best]
        return distances, indices

    def _search(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The backend's k nearest by the searched values: (m, k) distances and indices."""
        if self.backend == "kdtree":
            distances, indices = self._tree.query(queries, k=k)
            distances, indices = distances.reshape(len(queries), k), indices.reshape(len(queries), k)
        else:
            squared, indices = self._faiss.search(queries, k)
            unfilled = (indices < 0).any(axis=1)  # hnsw: the graph search reached fewer than k (k near the map size)
            if unfilled.any():
                squared[unfilled], indices[unfilled] = _faiss(self.backend).knn(queries[unfilled], self._searched, k)
            distances = np.sqrt(np.maximum(squared, 0.0))
        return distances, indices

    def query_radius(self, fingerprint: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Distances and indices (nearest first) of all fingerprints within ``radius`` of one query.

        hnsw has no range search: its k-NN search is repeated with k doubled until its farthest answer lies
        beyond the radius (or k covers the map), then filtered. Approximate like its k-NN answers: a
        fingerprint the graph search misses is missing here too. Not on a re-ranked index: its distance has no
        radius search.
        """
        if self.rerank is not None:
            raise ValueError("a re-ranked index answers k-nearest queries only")
        query = np.asarray(fingerprint, dtype=np.float32)
        if self.backend == "kdtree":
            indices = np.asarray(self._tree.query_ball_point(query, radius), dtype=np.int64)
        elif self.backend == "faiss":
            _, _, indices = self._faiss.range_search(query[None], radius * radius)
            indices = indices.astype(np.int64)
        else:
            k = min(32, len(self))
            while True:
                distances, indices = self.query(query, k)
                if k == len(self) or distances[-1] > radius:
                    break
                k = min(2 * k, len(self))
            indices = indices[distances <= radius].astype(np.int64)
        distances = np.linalg.norm(self.fingerprints[indices] - query, axis=1)
        order = np.argsort(distances, kind="stable")
        return distances[order], indices[order]
