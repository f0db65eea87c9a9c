"""Handcrafted baselines (known inputs, invariances) and the fingerprint index."""

import numpy as np
import pytest

from locnet.baselines import scan_context as sc
from locnet.baselines.esf import esf
from locnet.baselines.fast_histogram import fast_histogram
from locnet.baselines.spin_image import spin_image
from locnet.index import FingerprintIndex
from locnet.inference import load_fingerprinter


def yaw(points, angle):
    c, s = np.cos(angle), np.sin(angle)
    return points @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(3)
    walls = rng.uniform(-40, 40, (4000, 3)) * [1, 1, 0.1] + [0, 0, 1.0]
    return walls


def test_fast_histogram_known_ranges():
    points = np.array([[0.5, 0, 0], [0, 1.5, 0], [0, 0, 1.2], [100.0, 0, 0]])  # 1 m buckets over [0, 80)
    h = fast_histogram(points)
    assert h.shape == (80,) and h[0] == 0.25 and h[1] == 0.5 and h.sum() == 0.75  # 100 m is out of range


def test_spin_image_and_fast_histogram_are_yaw_invariant(scene):
    for describe in (fast_histogram, spin_image):
        np.testing.assert_allclose(describe(scene), describe(yaw(scene, 1.1)), atol=1e-6)


def test_esf_is_invariant_to_rigid_motion(scene):
    moved = yaw(scene, 0.7) + [5.0, -3.0, 0.5]
    np.testing.assert_allclose(esf(scene), esf(moved), atol=1e-6)
    assert esf(scene).shape == (192,) and 2.9 < esf(scene).sum() <= 3.0  # three histograms, few samples out of range


def test_scan_context_grid_and_shift_distance(scene):
    grid = sc.scan_context(np.array([[1.0, 0.1, 0.5], [1.0, 0.1, -0.5], [0.0, -50.0, 3.0]]))
    assert grid.shape == (20, 60)
    assert grid[0, 0] == pytest.approx(2.5)  # max height + 2 m offset
    assert grid[12, 45] == pytest.approx(5.0)  # 50 m -> ring 12; azimuth 270 deg -> sector 45
    a = sc.scan_context(scene)
    b = sc.scan_context(yaw(scene, 2 * np.pi * 7 / 60))  # a rotation by 7 sectors
    assert sc.distance(a, b) < 0.05
    np.testing.assert_allclose(sc.ring_key(a), sc.ring_key(b), atol=0.05)
    other = sc.scan_context(np.random.default_rng(9).uniform(-40, 40, (4000, 3)))
    descriptors = np.stack([a, b, other])
    i, j = np.array([0, 0, 1]), np.array([1, 2, 2])
    fast = sc.pair_distances(descriptors, i, j)
    np.testing.assert_allclose(fast, [sc.distance(descriptors[x], descriptors[y]) for x, y in zip(i, j)], atol=1e-5)
    assert fast[0] < fast[1]
    # one query against many (a re-ranked shortlist): the same distances as the pairs
    np.testing.assert_allclose(sc.distances_to(a, descriptors[1:]), fast[:2], atol=1e-6)
    # ... also across the chunks it takes a shortlist in (50 here: 26 a chunk), empty columns included
    rng = np.random.default_rng(3)
    shortlist = np.stack([yaw(scene, angle) for angle in rng.uniform(0, 2 * np.pi, 49)])
    shortlist = np.concatenate([np.stack([sc.scan_context(points) for points in shortlist]), other[None]])
    many = np.concatenate([a[None], shortlist])
    pairs = sc.pair_distances(many, np.zeros(50, np.int64), np.arange(1, 51))
    np.testing.assert_allclose(sc.distances_to(a, shortlist), pairs, atol=1e-6)


def test_scan_context_grid_matches_the_polar_definition():
    points = np.random.default_rng(4).uniform([-90, -90, -3], [90, 90, 5], (30000, 3))
    radius, azimuth = np.hypot(points[:, 0], points[:, 1]), np.mod(np.arctan2(points[:, 1], points[:, 0]), 2 * np.pi)
    expected = np.zeros((sc.RINGS, sc.SECTORS))
    for (ring, sector), height in zip(
        zip((radius / sc.MAX_RANGE * sc.RINGS).astype(int), (azimuth / (2 * np.pi) * sc.SECTORS).astype(int)),
        np.maximum(points[:, 2] + sc.HEIGHT_OFFSET, 0),
    ):
        if ring < sc.RINGS:
            expected[ring, sector] = max(expected[ring, sector], height)
    np.testing.assert_allclose(sc.scan_context(points), expected, atol=1e-6)


def test_handcrafted_fingerprinters_share_the_interface(scene):
    for method, dim in (("fast-histogram", 80), ("spin-image", 200), ("esf", 192), ("scan-context", 20)):
        fp = load_fingerprinter(method)
        assert fp.dim == dim and fp.weights_sha256 is None and fp.suggested_threshold is None
        assert fp(scene).shape == (dim,)
    with pytest.raises(ValueError, match="unknown fingerprint method"):
        load_fingerprinter("sift")


def test_kdtree_index_matches_brute_force():
    rng = np.random.default_rng(0)
    data, queries = rng.normal(size=(300, 20)), rng.normal(size=(7, 20))
    index = FingerprintIndex(data)
    distances, indices = index.query(queries, k=3)
    brute = np.linalg.norm(queries[:, None] - data[None], axis=2)
    np.testing.assert_array_equal(indices, np.argsort(brute, axis=1)[:, :3])
    np.testing.assert_allclose(distances, np.sort(brute, axis=1)[:, :3], rtol=1e-5)
    d1, i1 = index.query(queries[0], k=1)
    assert i1.shape == (1,) and i1[0] == indices[0, 0]
    radius = float(np.sort(brute[0])[10])
    rd, ri = index.query_radius(queries[0], radius)
    assert set(ri) == set(np.flatnonzero(brute[0] <= radius)) and np.all(np.diff(rd) >= 0)


def test_faiss_backend_or_clear_error():
    data = np.random.default_rng(1).normal(size=(50, 8))
    try:
        import faiss  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="faiss-cpu"):
            FingerprintIndex(data, backend="faiss")
        return
    d, i = FingerprintIndex(data, backend="faiss").query(data[:3], k=2)
    np.testing.assert_array_equal(i[:, 0], [0, 1, 2])
