"""Odometry rescue: a registration that fits the previous scan poorly is retried from other initial guesses."""

from pathlib import Path

import numpy as np
import pytest

from slam.config import load_config
from slam.datasets.base import FrameRange, SubsetLog
from slam.datasets.registry import open_drive_log
from slam.metrics import absolute_trajectory_error
from slam.odometry import Odometry, Rescue
from slam.odometry_health import OdometryHealth
from slam.sim import simulate_drive
from slam.types import inv, pose_error

pytestmark = pytest.mark.slow

FIRST = 170  # route poses 170-289 of the town: a straight, its first 90 deg corner (~200-260), a straight


@pytest.fixture(scope="module")
def town_corner(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("corner") / "log"
    return simulate_drive("town", "vlp16", 0, out, FrameRange(FIRST, 290), seed=0, progress=False)


def run_odometry(log, rescue: bool, **overrides) -> tuple[Odometry, np.ndarray, list[int], np.ndarray]:
    """The odometry, its poses, how many times each frame went through KISS-ICP's registration, and each frame's
    deskew error (deg)."""
    config = load_config(overrides={"odometry.rescue": rescue} | {f"odometry.{k}": v for k, v in overrides.items()})
    odometry = Odometry(config.odometry, config.data)
    registration = odometry._registration.registration  # KISS-ICP's own
    align, calls = registration.align_points_to_map, []

    def counted(*args, **kwargs):
        calls[-1] += 1
        return align(*args, **kwargs)

    registration.align_points_to_map = counted
    poses, deskew_errors = [], []
    for i in range(len(log)):
        calls.append(0)
        poses.append(odometry.register_frame(log[i]))
        deskew_errors.append(odometry.deskew_error_deg)
    return odometry, np.stack(poses), calls, np.array(deskew_errors)


def test_a_fast_turn_at_a_low_rate_is_rescued(town_corner):
    # 5 Hz on the straights, 2.5 Hz through the corner (a slow sensor, or every other frame dropped): the turn
    # rate then changes by up to 20 deg between frames and the constant-velocity guess misses by as much.
    offsets = np.r_[np.arange(0, 30, 2), np.arange(30, 80, 4), np.arange(80, 120, 2)]
    log = SubsetLog(open_drive_log(town_corner, load_config().data), offsets)
    before, after = list(offsets).index(30) - 1, list(offsets).index(80) + 1  # the corner lies in between
    truth = inv(log.gt_poses[before]) @ log.gt_poses[after]
    errors = {}
    for rescue in (False, True):
        odometry, poses, _, _ = run_odometry(log, rescue)
        error_m, error_rad = pose_error(truth, inv(poses[before]) @ poses[after])
        errors[rescue] = (error_m, np.degrees(error_rad), odometry.rescues)
    assert errors[False][1] > 10.0 and not errors[False][2], errors  # lost: KISS-ICP alone
    error_m, error_deg, rescues = errors[True]
    assert error_m < 1.0 and error_deg < 3.0, errors
    assert rescues and all(r.unmatched_after < r.unmatched_before - 0.05 for r in rescues), rescues
    stamps = [log[i].stamp for i in range(before, after + 1)]
    assert all(stamps[0] <= r.stamp <= stamps[-1] for r in rescues), (rescues, stamps)


def test_a_log_that_starts_while_driving_at_a_low_rate_is_picked_up(town_corner):
    # Every 4th frame of the straight before the corner (2.5 Hz at ~10 m/s: 4 m between frames), no start-up: a
    # first registration from standing still misses by those 4 m, beyond ICP's reach, and the odometry stays put.
    log = SubsetLog(open_drive_log(town_corner, load_config().data), np.arange(0, 30, 4))
    truth = inv(log.gt_poses[0]) @ log.gt_poses[-1]
    stuck, _, _, _ = run_odometry(log, rescue=True, rescue_start_speeds=[])
    assert pose_error(truth, stuck.poses[-1])[0] > 10.0 and stuck.rescues == []
    odometry, poses, _, _ = run_odometry(log, rescue=True)
    assert pose_error(truth, poses[-1])[0] < 1.0
    assert [r.guess for r in odometry.rescues] == ["forward 5 m/s"]  # once: then its motion carries on
    assert odometry.rescues[0].stamp == log[1].stamp


def test_good_frames_are_registered_once_and_as_without_the_rescue(town_corner):
    log = open_drive_log(town_corner, load_config().data)  # 10 Hz, the corner included: every frame is good
    # (the corner's frames get their deskew refined, one registration more each: not what this test counts)
    odometry, poses, calls, _ = run_odometry(log, rescue=True)
    assert calls == [1] * len(log) and odometry.rescues == []
    _, unchecked, _, _ = run_odometry(log, rescue=False)
    np.testing.assert_allclose(poses, unchecked, atol=1e-9)  # KISS-ICP's threaded sums differ in the last bits


def test_rescues_are_reported_with_their_frames():
    health = OdometryHealth(load_config().odometry)
    scan = np.random.default_rng(0).uniform(-20.0, 20.0, (2000, 3))
    for index in range(10):
        rescue = Rescue(0.1 * index, "yaw -10 deg" if index < 6 else "no motion", 0.6 + 0.01 * index, 0.2)
        health.check(index, 0.1 * index, scan, np.eye(4), rescue if index in (4, 5, 6, 8) else None)
    rescued = [w for w in health.warnings() if "odometry rescued" in w]
    assert len(rescued) == 2, rescued
    assert rescued[0].startswith("frames 4-6:") and "66%" in rescued[0] and "yaw -10 deg, no motion" in rescued[0]
    assert rescued[1].startswith("frame 8:") and "68%" in rescued[1]


def test_an_open_scene_is_not_rescued_into_standing_still(tmp_path, shared_file):
    # Simulated scans on the real KITTI 06 trajectory, route poses 680-719: an open square whose distant points are
    # sparse. Judged against the previous scan alone, trials from "no motion" and small yaws fitted better than the
    # true motion there, and three wrong rescues put this stretch's odometry ~1 m off (ATE 0.98 m; the whole drive
    # ended 50 m off). Judged against KISS-ICP's local map, no trial wins.
    shared_file("kitti/poses/06.txt")
    log = open_drive_log(simulate_drive("kitti06", "hdl64", 0, tmp_path / "log", FrameRange(680, 720), progress=False))
    odometry, poses, _, _ = run_odometry(log, rescue=True)
    assert odometry.rescues == [], odometry.rescues
    assert absolute_trajectory_error(log.gt_poses, poses).rmse < 0.4


def test_a_5hz_corner_is_deskewed_with_its_own_motion(tmp_path):
    # A sensor spinning at 5 Hz through the town's first corner: each sweep turns up to 18 deg there, several
    # degrees unlike the previous frame's, so the constant-velocity deskew bends the scans.
    log = open_drive_log(
        simulate_drive("town", "hdl64-5hz", 0, tmp_path / "log", FrameRange(FIRST, 290, 2), progress=False),
        load_config().data,
    )
    truth = log.gt_poses
    errors, refined, deskew_errors = {}, {}, {}
    for limit in (None, 1.0):  # off (the default) and on, as docs/benchmarks.md measures it
        odometry, poses, calls, deskew_errors[limit] = run_odometry(log, rescue=True, deskew_refine_deg=limit)
        # from the 5th frame on: the drive starts in motion, and run_odometry starts from standing still
        steps = [pose_error(inv(truth[i - 1]) @ truth[i], inv(poses[i - 1]) @ poses[i]) for i in range(5, len(log))]
        errors[limit] = np.array([(m, np.degrees(r)) for m, r in steps])
        refined[limit] = odometry.refined_deskews
    plain, refining = errors[None], errors[1.0]
    assert refined[None] == 0 and 0 < max(refined.values()) < len(log) // 3, refined  # the corner's frames only
    assert plain[:, 0].max() > 0.3, plain.max(axis=0)  # the constant-velocity deskew misses in the corner
    assert refining[:, 0].max() < 0.7 * plain[:, 0].max(), (refining.max(axis=0), plain.max(axis=0))
    assert refining[:, 0].mean() < plain[:, 0].mean(), (refining.mean(axis=0), plain.mean(axis=0))
    # The deskew error marks the corner's onset: past loop verification's limit at the frame whose step misses
    # most, small on the straight before the corner; deskewed with their own motion, the frames there err less.
    limit, worst = load_config().verification.max_deskew_error_deg, 5 + int(np.argmax(plain[:, 0]))
    assert deskew_errors[None][worst] > limit and deskew_errors[None][:12].max() < 0.5, deskew_errors[None]
    assert deskew_errors[1.0][worst] < deskew_errors[None][worst]
