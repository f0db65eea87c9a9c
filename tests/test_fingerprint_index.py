"""FingerprintIndex backends: the approximate HNSW one answers like the exact ones on easy data, range queries
work on every backend, and a missing faiss is a clear error (or, for ``auto``, the kd-tree)."""

import sys

import numpy as np
import pytest
from pydantic import ValidationError

from locnet import index as fingerprint_index
from locnet.index import FingerprintIndex, Rerank
from slam.config import load_config


def clustered(seed: int = 0, places: int = 60, visits: int = 5, d: int = 32):
    """Places far apart, each visited a few times with a small change: every query's nearest is unambiguous."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(0.0, 10.0, (places, d))
    data = centres.repeat(visits, axis=0) + rng.normal(0.0, 0.3, (places * visits, d))
    queries = centres[rng.integers(0, places, 40)] + rng.normal(0.0, 0.3, (40, d))
    return data.astype(np.float32), queries.astype(np.float32)


def test_hnsw_answers_like_the_exact_search():
    pytest.importorskip("faiss")
    data, queries = clustered()
    exact, hnsw = FingerprintIndex(data, "kdtree"), FingerprintIndex(data, "hnsw")
    d_exact, i_exact = exact.query(queries, k=3)
    d_hnsw, i_hnsw = hnsw.query(queries, k=3)
    np.testing.assert_array_equal(i_hnsw, i_exact)
    np.testing.assert_allclose(d_hnsw, d_exact, rtol=1e-4)
    d1, i1 = hnsw.query(queries[0], k=1)
    assert i1.shape == (1,) and i1[0] == i_exact[0, 0]
    _, i_all = hnsw.query(queries[0], k=10_000)  # k beyond the map: every keyframe once
    assert sorted(i_all) == list(range(len(data)))


@pytest.mark.parametrize("backend", ["kdtree", "faiss", "hnsw"])
def test_query_radius_on_every_backend(backend):
    if backend != "kdtree":
        pytest.importorskip("faiss")
    data, queries = clustered(places=4, visits=60)  # a radius around one place holds its 60 visits (> the first k)
    index = FingerprintIndex(data, backend)
    brute = np.linalg.norm(data - queries[0], axis=1)
    for radius in (float(np.sort(brute)[5]), 10.0, 0.0):
        distances, indices = index.query_radius(queries[0], radius)
        assert set(indices) == set(np.flatnonzero(brute <= radius))
        assert np.all(np.diff(distances) >= 0) and np.all(distances <= radius + 1e-5)
    assert len(index.query_radius(queries[0], 10.0)[1]) == 60
    assert len(index.query_radius(queries[0], 1e6)[1]) == len(data)  # a radius over the whole map


def test_auto_picks_hnsw_for_large_maps_only(monkeypatch):
    pytest.importorskip("faiss")
    data, _ = clustered()
    monkeypatch.setattr(fingerprint_index, "AUTO_HNSW_MIN", len(data))
    assert FingerprintIndex(data, "auto").backend == "hnsw"
    assert FingerprintIndex(data[:-1], "auto").backend == "kdtree"
    # a re-ranked index fetches a shortlist, which the kd-tree finds slowly in large maps: hnsw from a smaller size
    rerank = Rerank(index_dims=4, shortlist=50, distance=lambda q, c: np.linalg.norm(c - q, axis=1))
    monkeypatch.setattr(fingerprint_index, "AUTO_HNSW_MIN", 10 * len(data))
    monkeypatch.setattr(fingerprint_index, "AUTO_HNSW_MIN_RERANKED", len(data))
    assert FingerprintIndex(data, "auto", rerank=rerank).backend == "hnsw"
    assert FingerprintIndex(data, "auto").backend == "kdtree"
    assert FingerprintIndex(data[:-1], "auto", rerank=rerank).backend == "kdtree"


def test_auto_searches_long_fingerprints_with_exact_faiss():
    pytest.importorskip("faiss")
    data, queries = clustered(d=fingerprint_index.AUTO_EXACT_FAISS_DIM + 1)
    index = FingerprintIndex(data, "auto")
    assert index.backend == "faiss"
    exact = FingerprintIndex(data, "kdtree")
    assert index.query(queries, k=3)[1].tolist() == exact.query(queries, k=3)[1].tolist()
    assert FingerprintIndex(clustered()[0], "auto").backend == "kdtree"  # short ones keep the kd-tree


def test_missing_faiss_is_a_clear_error(monkeypatch):
    data, queries = clustered()
    monkeypatch.setitem(sys.modules, "faiss", None)  # import faiss now raises ImportError
    for backend in ("faiss", "hnsw"):
        with pytest.raises(ImportError, match=r"pip install 'locnet-slam\[faiss\]'"):
            FingerprintIndex(data, backend)
        with pytest.raises(ValidationError, match=r"pip install 'locnet-slam\[faiss\]'"):
            load_config(None, {"reloc.index_backend": backend})
    monkeypatch.setattr(fingerprint_index, "AUTO_HNSW_MIN", 1)
    index = FingerprintIndex(data, "auto")  # the product keeps working without faiss
    assert index.backend == "kdtree"
    assert index.query(queries[0], k=1)[1][0] == FingerprintIndex(data).query(queries[0], k=1)[1][0]
    assert load_config(None, {"loops.index_backend": "auto"}).loops.index_backend == "auto"
    with pytest.raises(ValueError, match="unknown index backend"):
        FingerprintIndex(data, "annoy")


def test_relocalizer_matches_through_the_configured_backend():
    pytest.importorskip("faiss")
    from slam.config import RelocConfig
    from slam.relocalization import Relocalizer
    from slam.types import se2_to_se3

    data, queries = clustered(places=30, visits=4)
    keyframes = np.stack([se2_to_se3(float(i), 0.0, 0.0) for i in range(len(data))])
    cloud = np.random.default_rng(0).uniform(-20.0, 20.0, (2000, 3))
    answers = {}
    for backend in ("kdtree", "hnsw"):
        relocalizer = Relocalizer(keyframes, data, cloud, RelocConfig(index_backend=backend, top_k=3))
        assert relocalizer.fingerprint_index.backend == backend
        answers[backend] = (relocalizer.max_fingerprint_distance, [relocalizer.match(q) for q in queries])
    assert answers["hnsw"][0] == pytest.approx(answers["kdtree"][0], rel=1e-5)
    for (xy_hnsw, d_hnsw), (xy_kdtree, d_kdtree) in zip(answers["hnsw"][1], answers["kdtree"][1]):
        np.testing.assert_array_equal(xy_hnsw, xy_kdtree)
        assert d_hnsw == pytest.approx(d_kdtree, rel=1e-5)


def test_a_reranked_index_orders_its_shortlist_by_the_rerank_distance():
    data, queries = clustered(d=8)
    extra = np.random.default_rng(1).normal(0.0, 1.0, (len(data), 4)).astype(np.float32)
    fingerprints = np.hstack([data, extra])  # 8 searched values, 4 more only the re-ranking reads

    def l1(query, candidates):  # any distance over all 12 values
        return np.abs(candidates - query).sum(axis=1)

    whole = FingerprintIndex(fingerprints, rerank=fingerprint_index.Rerank(8, len(data), l1))
    distances, indices = whole.query(fingerprints[7], k=5)  # a shortlist of the whole map: the exact L1 ranking
    expected = np.argsort(l1(fingerprints[7], fingerprints), kind="stable")[:5]
    np.testing.assert_array_equal(indices, expected)
    np.testing.assert_allclose(distances, l1(fingerprints[7], fingerprints[expected]), rtol=1e-6)
    # a short shortlist: only the searched values' nearest are re-ranked
    short = FingerprintIndex(fingerprints, rerank=fingerprint_index.Rerank(8, 5, l1))
    _, nearest = FingerprintIndex(data).query(queries, k=5)
    both = np.hstack([queries, np.zeros((len(queries), 4), np.float32)])
    d2, i2 = short.query(both, k=3)
    assert i2.shape == d2.shape == (len(queries), 3)
    for row in range(len(queries)):
        assert set(i2[row]) <= set(nearest[row])
        np.testing.assert_array_equal(
            i2[row], nearest[row][np.argsort(l1(both[row], fingerprints[nearest[row]]), kind="stable")[:3]]
        )
    with pytest.raises(ValueError, match="k-nearest"):
        short.query_radius(both[0], 1.0)
    with pytest.raises(ValueError, match="at least 20"):
        FingerprintIndex(fingerprints, rerank=fingerprint_index.Rerank(20, 5, l1))
