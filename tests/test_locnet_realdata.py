"""Shipped LocNet weights on real KITTI scans: consecutive scans have closer fingerprints than far-apart ones."""

import numpy as np
import pytest

from locnet.inference import DEFAULT_WEIGHTS, load_fingerprinter


@pytest.fixture(scope="module")
def fingerprints(shared_file):
    scans = shared_file("kitti/sequences/00/velodyne")
    from slam.datasets.rings import recover_rings

    fingerprinter = load_fingerprinter("locnet")
    out = {}
    for frame_id in (0, 1, 94, 95, 198, 199):
        points = np.fromfile(scans / f"{frame_id:06d}.bin", dtype=np.float32).reshape(-1, 4)[:, :3].astype(np.float64)
        out[frame_id] = fingerprinter(points, recover_rings(points, expected_rings=64)[0])
    return out


@pytest.mark.shared_data
def test_shipped_weights_separate_near_and_far_real_scans(fingerprints):
    d = lambda a, b: float(np.linalg.norm(fingerprints[a] - fingerprints[b]))  # noqa: E731
    near = [d(0, 1), d(94, 95), d(198, 199)]
    far = [d(95, 198), d(0, 198)]
    assert max(near) < min(far), f"consecutive {near} vs far {far}"


def test_shipped_weights_metadata():
    fingerprinter = load_fingerprinter("locnet")
    assert fingerprinter.dim == 20 and fingerprinter.suggested_threshold > 0
    assert len(DEFAULT_WEIGHTS.read_bytes()) < 5e6
