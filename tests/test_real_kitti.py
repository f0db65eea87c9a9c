"""Real KITTI ground truth through our loader: the relative pose 94 -> 95 aligns scan 95 onto scan 94."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from slam.datasets import open_drive_log
from slam.types import inv, transform_points


@pytest.fixture(scope="module")
def kitti(shared_file):
    shared_file("kitti/sequences/00/velodyne/000094.bin")
    return open_drive_log(shared_file("kitti"))


def test_loader_sees_sparse_sequence(kitti):
    assert kitti.format == "kitti"
    assert list(kitti.frame_ids) == [0, 1, 2, 3, 4, 5, 94, 95, 198, 199]
    assert kitti.gt_poses.shape == (10, 4, 4)
    np.testing.assert_allclose(kitti.gt_poses[0], np.eye(4), atol=1e-6)  # inv(Tr) @ I @ Tr
    assert np.all(np.diff(kitti.stamps) > 0)


def test_gt_relative_pose_aligns_consecutive_scans(kitti):
    i94, i95 = list(kitti.frame_ids).index(94), list(kitti.frame_ids).index(95)
    scan94, scan95 = kitti[i94].points, kitti[i95].points
    tree = cKDTree(scan94)
    relative = inv(kitti.gt_poses[i94]) @ kitti.gt_poses[i95]  # lidar94_T_lidar95
    median_nn = lambda T: np.median(tree.query(transform_points(T, scan95[::10]))[0])  # noqa: E731
    unaligned, aligned, wrong_way = median_nn(np.eye(4)), median_nn(relative), median_nn(inv(relative))
    assert np.linalg.norm(relative[:3, 3]) > 0.3  # the car moved (0.47 m): the test means something
    assert aligned < 0.6 * unaligned
    assert aligned < 0.6 * wrong_way  # a mixed-up convention (inverse pose) would fail here
    assert aligned < 0.05


def test_lidar_frame_moves_forward_along_x(kitti):
    # In the LiDAR frame the car drives along +x; in the camera frame it would be +z.
    step = inv(kitti.gt_poses[0]) @ kitti.gt_poses[1]
    assert step[0, 3] > 0.5 and abs(step[2, 3]) < 0.1
