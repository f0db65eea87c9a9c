"""ATE / RPE / KITTI drift on trajectories with known answers."""

import numpy as np
import pytest
from kiss_icp.metrics import absolute_trajectory_error as kiss_ate
from scipy.spatial.transform import Rotation

from slam.metrics import absolute_trajectory_error, kitti_drift, relative_pose_error, tracking_errors, trajectory_length
from slam.types import se3


def _curvy_path(n=300, step=1.0):
    """A planar S-curve with poses heading along the path (non-degenerate for alignment)."""
    s = np.arange(n) * step
    x, y = s, 20 * np.sin(s / 40)
    yaw = np.arctan2(np.gradient(y), np.gradient(x))
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.from_euler("z", yaw[:, None]).as_matrix()
    poses[:, :3, 3] = np.column_stack([x, y, 0.1 * np.sin(s / 15)])
    return poses


def test_ate_is_zero_for_rigidly_moved_copy():
    gt = _curvy_path()
    offset = se3(Rotation.from_euler("zyx", [30, 5, -3], degrees=True).as_matrix(), [100, -40, 7])
    ate = absolute_trajectory_error(gt, offset @ gt)
    assert ate.rmse < 1e-6 and ate.rotation_rmse_deg < 1e-4
    np.testing.assert_allclose(ate.alignment @ offset, np.eye(4), atol=1e-6)


def test_ate_of_known_noise_and_unaligned_offset():
    gt = _curvy_path()
    rng = np.random.default_rng(0)
    est = gt.copy()
    est[:, :3, 3] += rng.normal(0, 0.1, (len(gt), 3))
    ate = absolute_trajectory_error(gt, est)
    assert ate.rmse == pytest.approx(0.1 * np.sqrt(3), rel=0.1)
    assert ate.rmse == pytest.approx(kiss_ate(gt, est)[1], rel=1e-3)  # the library agrees (it returns rot, trans)
    shifted = gt.copy()
    shifted[:, :3, 3] += [3.0, 4.0, 0.0]
    assert absolute_trajectory_error(gt, shifted, align=False).rmse == pytest.approx(5.0)
    assert absolute_trajectory_error(gt, shifted).rmse < 1e-6


def test_rpe_of_constant_step_error():
    gt = _curvy_path(100)
    est = gt.copy()
    # Every step gains 2 cm along the local x axis: RPE at delta d is 2 cm * d (straight-ish path).
    deltas = np.array([inv_step[:3, 3] for inv_step in np.linalg.inv(gt[:-1]) @ gt[1:]])
    for i in range(1, len(gt)):
        step = np.linalg.inv(gt[i - 1]) @ gt[i]
        step[:3, 3] *= 1 + 0.02 / np.linalg.norm(deltas[i - 1])
        est[i] = est[i - 1] @ step
    rpe = relative_pose_error(gt, est, delta=1)
    assert rpe.translation_rmse == pytest.approx(0.02, rel=1e-6)
    assert rpe.rotation_rmse_deg < 1e-6
    assert relative_pose_error(gt, gt, delta=5).translation_rmse < 1e-9
    with pytest.raises(ValueError):
        relative_pose_error(gt, est, delta=len(gt))


def test_rpe_rotation():
    gt = _curvy_path(50)
    est = gt @ se3(Rotation.from_euler("z", 2, degrees=True).as_matrix())  # each pose turned 2 deg in place
    rpe = relative_pose_error(gt, est, delta=1)
    assert rpe.rotation_rmse_deg < 1e-6  # a constant body-frame rotation cancels in relative poses ...
    assert rpe.translation_rmse > 0.01  # ... but rotates the relative translation


def test_kitti_drift_of_one_percent_scale_error():
    gt = np.tile(np.eye(4), (1200, 1, 1))
    gt[:, 0, 3] = np.arange(1200)  # straight, 1 m per frame: segment chords equal their lengths
    est = gt.copy()
    est[:, :3, 3] *= 1.01
    drift = kitti_drift(gt, est)
    # The devkit divides by the nominal segment length while the segment ends on the first frame beyond it
    # (L + 1 m), hence slightly above 1 %.
    assert drift.translation_percent == pytest.approx(1.0, abs=0.01)
    assert drift.translation_percent > 1.0
    assert drift.rotation_deg_per_m < 1e-4
    assert kitti_drift(gt, gt).translation_percent < 1e-3


def test_kitti_drift_of_known_rotation_rate():
    n = 1200
    gt = np.tile(np.eye(4), (n, 1, 1))
    gt[:, 0, 3] = np.arange(n)  # straight line, 1 m per frame
    est = gt.copy()
    est[:, :3, :3] = Rotation.from_euler("z", 0.01 * np.arange(n)[:, None], degrees=True).as_matrix()
    assert kitti_drift(gt, est).rotation_deg_per_m == pytest.approx(0.01, rel=0.02)


def test_short_trajectory_has_no_drift_and_length():
    gt = _curvy_path(50)
    assert kitti_drift(gt, gt) is None
    straight = np.tile(np.eye(4), (11, 1, 1))
    straight[:, 1, 3] = np.arange(11) * 2.0
    assert trajectory_length(straight) == pytest.approx(20.0)


def test_shape_mismatch():
    with pytest.raises(ValueError, match="same length"):
        absolute_trajectory_error(np.tile(np.eye(4), (5, 1, 1)), np.tile(np.eye(4), (4, 1, 1)))


def test_tracking_errors_count_heading_not_pitch_and_roll():
    """The paper's tracking accuracy counts heading (yaw) error: a pitch/roll tilt of the estimate is not one."""
    truth = _curvy_path(4)
    tilted = truth.copy()
    tilted[0, :3, :3] = truth[0, :3, :3] @ Rotation.from_euler("xy", [0.5, -0.4], degrees=True).as_matrix()
    tilted[1, :3, :3] = truth[1, :3, :3] @ Rotation.from_euler("z", 0.3, degrees=True).as_matrix()
    tilted[2, :3, :3] = truth[2, :3, :3] @ Rotation.from_euler("z", 359.9, degrees=True).as_matrix()  # wraps to -0.1
    tilted[3, :3, 3] += [0.03, -0.04, 0.0]
    position, heading = tracking_errors(truth, tilted)
    np.testing.assert_allclose(position, [0.0, 0.0, 0.0, 0.05], atol=1e-12)
    np.testing.assert_allclose(heading, [0.0, 0.3, 0.1, 0.0], atol=0.02)  # the tilt leaks ~0.002 deg into yaw
