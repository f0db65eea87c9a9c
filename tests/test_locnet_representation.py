"""Ring-histogram representation: known inputs, normalisation, and yaw invariance on real KITTI scans."""

from pathlib import Path

import numpy as np
import pytest

from locnet.azimuth import pseudo_azimuth
from locnet.config import RepresentationConfig
from locnet.errors import InputError
from locnet.representation import ring_histograms
from slam.fingerprints import frame_representation
from slam.types import DataError, Frame


def circle(radius: float, count: int, z: float = 0.0) -> np.ndarray:
    angle = np.linspace(0, 2 * np.pi, count, endpoint=False)
    return np.column_stack([radius * np.cos(angle), radius * np.sin(angle), np.full(count, z)])


def test_pseudo_azimuth_orders_and_bins_like_the_azimuth():
    rng = np.random.default_rng(3)
    xy = np.vstack([rng.normal(0, 30, (20000, 2)), [[1, 0], [0, 1], [-1, 0], [0, -1], [1, -1e-7]]]).astype(np.float32)
    azimuth = np.mod(np.arctan2(xy[:, 1].astype(np.float64), xy[:, 0]), 2 * np.pi)
    pseudo = pseudo_azimuth(xy[:, 0], xy[:, 1])
    assert pseudo.min() >= 0 and pseudo.max() <= 4  # 4: rounding just below 2 pi
    assert pseudo[-5:-1].tolist() == [0, 1, 2, 3]  # the axes
    order = np.argsort(azimuth)
    assert np.all(np.diff(pseudo[order]) >= 0)  # increasing in the azimuth: the same sort
    assert pseudo[-1] == pytest.approx(4, abs=1e-6)  # just below 2 pi


def test_uniform_ring_fills_one_bucket():
    config = RepresentationConfig(rings=4)
    # 10 m circle, 1000 points: chord = 2 * 10 * sin(pi / 1000) = 6.28 cm -> bucket floor((0.0628 - 0.01) / 0.005) = 10
    image = ring_histograms(circle(10.0, 1000), np.full(1000, 2), config)
    assert image.shape == (4, 80) and image.dtype == np.float32
    assert image[2, 10] == pytest.approx(1.0)  # every point (the ring is closed) in one bucket, normalised
    assert image.sum() == pytest.approx(1.0)
    assert not image[[0, 1, 3]].any()  # missing rings are zero rows


def test_out_of_range_distances_and_low_points_are_dropped():
    config = RepresentationConfig(rings=2)
    sparse = circle(30.0, 100)  # chords of 1.9 m: beyond d_max
    low = circle(10.0, 1000, z=-3.5)  # below z_min
    points = np.vstack([sparse, low])
    ring = np.r_[np.zeros(100, int), np.ones(1000, int)]
    image = ring_histograms(points, ring, config)
    assert not image.any()


def sensor_rings(elevations_deg, radius: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """One circle per ring at the ring's elevation, ring k with 1000 + 200 k points (its own bucket)."""
    rings = [circle(radius, 1000 + 200 * k, z=radius * np.tan(np.radians(e))) for k, e in enumerate(elevations_deg)]
    return np.vstack(rings), np.repeat(np.arange(len(rings)), [len(r) for r in rings])


def test_elevation_rows_place_each_ring_at_its_angle():
    # 8 rows of 5 deg from +15 to -25 deg; rings at +12.5 (row 0), -2.5 (row 3) and -12.5 deg (row 5).
    config = RepresentationConfig(rings=8, ring_rows="elevation", elevation_fill_deg=0.0)
    points, ring = sensor_rings([12.5, -2.5, -12.5])
    image = ring_histograms(points, ring, config)
    by_beam = ring_histograms(points, ring, RepresentationConfig(rings=8))
    np.testing.assert_array_equal(image[[0, 3, 5]], by_beam[[0, 1, 2]])  # the rings' own histograms, moved
    assert not image[[1, 2, 4, 6, 7]].any()  # no ring there, none within 0 deg to fill from
    # Rings of one row are pooled: each keeps its share of the row's points.
    pooled = ring_histograms(*sensor_rings([12.0, 13.0]), config)
    assert pooled[0].sum() == pytest.approx(1.0) and not pooled[1:].any()
    assert pooled[0][pooled[0] > 0] == pytest.approx([1200 / 2200, 1000 / 2200])  # denser ring: shorter chords


def test_elevation_rows_fill_gaps_from_the_nearest_ring_and_keep_every_ring():
    # A VLP-16-like fan at 2 deg steps on 0.625 deg rows: no row between its rings stays empty.
    vlp16 = np.linspace(15.0, -15.0, 16)
    config = RepresentationConfig(ring_rows="elevation")  # 64 rows, +15 to -25 deg, fill within 1.5 deg
    image = ring_histograms(*sensor_rings(vlp16), config)
    filled = np.flatnonzero(image.sum(axis=1) > 0)
    centres = 15.0 - (filled + 0.5) * 0.625
    assert filled[0] == 0 and np.all(np.diff(filled) == 1)  # contiguous from the top
    assert centres[-1] == pytest.approx(-15.0 - 1.5, abs=0.625)  # down to the lowest ring's fill
    # Ring ids beyond the image's N rows still count when rows are elevations (an OS1-128 has 128).
    points, ring = sensor_rings([-5.0])
    rows = ring_histograms(points, ring + 100, config).sum(axis=1)
    assert rows.max() == pytest.approx(1.0) and rows[int((15.0 + 5.0) / 0.625)] == pytest.approx(1.0)
    assert not ring_histograms(points, ring + 100, RepresentationConfig()).any()  # by beam, ring 100 is dropped


def test_elevation_rows_are_yaw_invariant():
    points, ring = sensor_rings(np.linspace(2.0, -24.0, 20))
    turn = np.radians(37.0)
    rotation = np.array([[np.cos(turn), -np.sin(turn), 0], [np.sin(turn), np.cos(turn), 0], [0, 0, 1]])
    config = RepresentationConfig(ring_rows="elevation")
    np.testing.assert_allclose(
        ring_histograms(points @ rotation.T, ring, config), ring_histograms(points, ring, config), atol=2e-3
    )


def test_elevation_span_is_checked():
    with pytest.raises(ValueError, match="elevation_top_deg"):
        RepresentationConfig(elevation_top_deg=-30.0)


def test_point_order_does_not_matter():
    rng = np.random.default_rng(0)
    points = np.vstack([circle(8.0 + k, 700) + rng.normal(0, 0.01, (700, 3)) for k in range(3)])
    ring = np.repeat(np.arange(3), 700)
    perm = rng.permutation(len(points))
    config = RepresentationConfig(rings=3)
    np.testing.assert_allclose(ring_histograms(points, ring, config), ring_histograms(points[perm], ring[perm], config))


def test_image_matches_the_definition():
    """Against Sec. III-A computed directly: per ring, sort by the azimuth (arctan2), close the ring, bin the 2D
    distances in float64. Float32 rounding may move a distance that sits on a bucket edge into the next bucket."""
    rng = np.random.default_rng(5)
    config = RepresentationConfig(rings=6)
    points = np.vstack([circle(4.0 + 3 * k, 900) + rng.normal(0, 0.02, (900, 3)) for k in range(6)])
    points[:, 2] = rng.uniform(-2.5, 2, len(points))  # some below z_min
    ring = np.repeat(np.arange(6), 900)
    ring[rng.random(len(ring)) < 0.05] = rng.choice([-1, 6])  # some outside the image
    expected = np.zeros((config.rings, config.buckets))
    for r in range(config.rings):
        kept = points[(ring == r) & (points[:, 2] >= config.z_min)]
        kept = kept[np.argsort(np.arctan2(kept[:, 1], kept[:, 0]))]
        distance = np.linalg.norm((kept - np.roll(kept, 1, axis=0))[:, :2], axis=1)
        bucket = np.floor((distance - config.d_min) / (config.d_max - config.d_min) * config.buckets).astype(int)
        inside = (bucket >= 0) & (bucket < config.buckets)
        expected[r] = np.bincount(bucket[inside], minlength=config.buckets) / len(kept)
    image = ring_histograms(points, ring, config)
    assert expected.sum(axis=1).min() > 0.5  # most distances inside the buckets
    assert np.abs(image - expected).sum(axis=1).max() <= 2 / 700  # at most one of the ~750 points of a ring moved


def test_frame_without_ring_is_bad_input():
    with pytest.raises(DataError, match="scan7"):
        frame_representation(Frame(np.zeros((10, 3)), 0.0, source="scan7"))
    with pytest.raises(InputError, match="ring"):
        ring_histograms(np.zeros((10, 3)), np.zeros(9))
    with pytest.raises(InputError, match="ring"):
        ring_histograms(np.zeros((10, 3)), None)


def read_kitti(path: Path):
    from slam.datasets.rings import recover_rings

    points = np.fromfile(path, dtype=np.float32).reshape(-1, 4)[:, :3].astype(np.float64)
    ring, n_rings = recover_rings(points, expected_rings=64)
    return points, ring, n_rings


@pytest.fixture(scope="module")
def kitti_scan(shared_file):
    return read_kitti(shared_file("kitti/sequences/00/velodyne/000000.bin"))


@pytest.mark.shared_data
def test_yaw_rotation_barely_changes_real_kitti_image(kitti_scan, shared_file):
    points, ring, n_rings = kitti_scan
    assert n_rings == 64
    image = ring_histograms(points, ring)
    assert image.sum() > 30  # most of the 64 rings hold in-range distances
    rng = np.random.default_rng(1)
    for yaw in rng.uniform(-np.pi, np.pi, 3):
        c, s = np.cos(yaw), np.sin(yaw)
        rotated = points @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T
        change = np.abs(ring_histograms(rotated, ring) - image).sum() / image.sum()
        assert change < 1e-3, f"yaw {yaw:.2f}: relative L1 change {change:.2e}"
    # for scale: the next real scan (~0.8 m further) changes the image far more than any rotation
    next_points, next_ring, _ = read_kitti(shared_file("kitti/sequences/00/velodyne/000001.bin"))
    assert np.abs(ring_histograms(next_points, next_ring) - image).sum() / image.sum() > 0.05
