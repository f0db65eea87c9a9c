"""Ring recovery on real HDL-64 (KITTI, firing order) and HDL-32E (interleaved PCD) scans and synthetic rings."""

import numpy as np
import open3d as o3d
import pytest

from slam.datasets.rings import elevation, normalize_rings, recover_rings


def _median_elevation(points, ring, n):
    el = elevation(points)
    return np.array([np.median(el[ring == k]) for k in range(n)])


@pytest.mark.parametrize("name", ["000000", "000095", "000199"])
def test_kitti_hdl64_has_64_rings_top_first(name, shared_file):
    raw = np.fromfile(shared_file(f"kitti/sequences/00/velodyne/{name}.bin"), dtype=np.float32).reshape(-1, 4)
    points = raw[:, :3].astype(np.float64)
    ring, n = recover_rings(points)
    assert n == 64
    assert ring.min() == 0 and ring.max() == 63
    assert np.all(np.diff(_median_elevation(points, ring, n)) < 0)  # ring 0 = top, monotonic
    assert np.bincount(ring).min() > 500  # no spurious sliver rings


@pytest.mark.parametrize("name", ["251370668", "251371071"])
def test_hdl32_has_32_rings(name, shared_file):
    cloud = o3d.t.io.read_point_cloud(str(shared_file(f"hdl32/{name}.pcd")))
    points = cloud.point.positions.numpy().astype(np.float64)
    points = points[np.linalg.norm(points, axis=1) > 0.5]
    ring, n = recover_rings(points)
    assert n == 32
    med = np.degrees(_median_elevation(points, ring, n))
    assert np.all(np.diff(med) < 0)
    assert med[0] == pytest.approx(10.67, abs=0.2) and med[-1] == pytest.approx(-30.67, abs=0.2)


def _synthetic_scan(n_rings=16, per_ring=900, jitter=0.0, seed=0):
    rng = np.random.default_rng(seed)
    elev = np.radians(np.linspace(15, -15, n_rings))
    rings, pts = [], []
    for k, e in enumerate(elev):
        az = np.linspace(0, 2 * np.pi, per_ring, endpoint=False) + rng.normal(0, jitter, per_ring)
        r = rng.uniform(5, 30, per_ring)
        pts.append(np.column_stack([r * np.cos(e) * np.cos(az), r * np.cos(e) * np.sin(az), r * np.sin(e)]))
        rings.append(np.full(per_ring, k))
    return np.concatenate(pts), np.concatenate(rings)


def test_firing_order_with_wrap_jitter():
    points, truth = _synthetic_scan(jitter=0.01)  # azimuth noise crosses the wrap back and forth
    ring, n = recover_rings(points)
    assert n == 16
    assert np.mean(ring == truth) > 0.99


def test_shuffled_order_uses_elevation_clusters():
    points, truth = _synthetic_scan()
    order = np.random.default_rng(1).permutation(len(points))
    ring, n = recover_rings(points[order])
    assert n == 16
    assert np.array_equal(ring, truth[order])


def test_normalize_rings_flips_bottom_first_numbering():
    points, truth = _synthetic_scan(n_rings=8)
    velodyne_style = 7 - truth  # Velodyne drivers count ring 0 from the bottom
    assert np.array_equal(normalize_rings(points, velodyne_style), truth)


def test_empty_scan():
    ring, n = recover_rings(np.zeros((0, 3)))
    assert n == 0 and len(ring) == 0
