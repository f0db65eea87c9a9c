"""Properties of the ring-histogram image (locnet.representation.ring_histograms) on random scans."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from locnet.config import RepresentationConfig
from locnet.representation import ring_histograms

CONFIG = RepresentationConfig(rings=8, buckets=20, d_min=0.01, d_max=2.0)


@st.composite
def scans(draw, max_per_ring: int = 60):
    """Rings of points at distinct azimuths (a spinning LiDAR never fires twice in one direction per ring)."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    sizes = draw(st.lists(st.integers(0, max_per_ring), min_size=1, max_size=CONFIG.rings))
    points, rings = [], []
    for ring, size in enumerate(sizes):
        azimuth = np.sort(rng.choice(100000, size, replace=False)) * (2 * np.pi / 100000) - np.pi
        radius = rng.uniform(1.0, 10.0, size)
        z = rng.uniform(-2.5, 2.0, size)
        points.append(np.column_stack([radius * np.cos(azimuth), radius * np.sin(azimuth), z]))
        rings.append(np.full(size, ring))
    return np.concatenate(points), np.concatenate(rings)


@settings(max_examples=60, deadline=None)
@given(scans())
def test_image_shape_and_row_sums(scan):
    points, ring = scan
    image = ring_histograms(points, ring, CONFIG)
    assert image.shape == (CONFIG.rings, CONFIG.buckets) and image.dtype == np.float32
    assert np.all(image >= 0) and np.all(image.sum(axis=1) <= 1.0 + 1e-6)
    empty = np.bincount(ring, minlength=CONFIG.rings) == 0
    assert not image[empty].any()  # a ring without points is a zero row


@settings(max_examples=60, deadline=None)
@given(scans(), st.integers(0, 2**32 - 1))
def test_point_order_does_not_matter(scan, seed):
    points, ring = scan
    order = np.random.default_rng(seed).permutation(len(points))
    np.testing.assert_array_equal(
        ring_histograms(points, ring, CONFIG), ring_histograms(points[order], ring[order], CONFIG)
    )


@settings(max_examples=60, deadline=None)
@given(scans(), st.integers(1, 3))
def test_quarter_turns_leave_the_image_unchanged(scan, quarters):
    """Yaw invariance, exactly: a quarter turn maps (x, y) to (-y, x) without rounding, and a closed ring's
    consecutive distances do not depend on where the azimuth sort starts."""
    points, ring = scan
    turned = points.copy()
    for _ in range(quarters):
        turned[:, 0], turned[:, 1] = -turned[:, 1].copy(), turned[:, 0].copy()
    np.testing.assert_array_equal(ring_histograms(points, ring, CONFIG), ring_histograms(turned, ring, CONFIG))


@settings(max_examples=40, deadline=None)
@given(scans(), st.integers(0, 2**32 - 1))
def test_points_outside_the_image_change_nothing(scan, seed):
    """Rings beyond N and points below z_min are dropped before the histograms are formed."""
    points, ring = scan
    rng = np.random.default_rng(seed)
    extra = rng.uniform(-10, 10, (30, 3))
    extra_ring = rng.integers(CONFIG.rings, 3 * CONFIG.rings, 30)
    low = np.column_stack([rng.uniform(-10, 10, (20, 2)), rng.uniform(-9, CONFIG.z_min - 0.01, 20)])
    more_points = np.vstack([points, extra, low])
    more_ring = np.concatenate([ring, extra_ring, rng.integers(0, CONFIG.rings, 20)])
    np.testing.assert_array_equal(
        ring_histograms(points, ring, CONFIG), ring_histograms(more_points, more_ring, CONFIG)
    )
