"""The odometry's start (``register_start``): a drive that starts at speed, and (with ``start_map_frames``) one whose
first scans see little but the ground, are registered without the offset that KISS-ICP's standing start from an
empty local map leaves between their first frames and the rest."""

import numpy as np
import pytest

from slam.config import load_config
from slam.datasets.base import FrameRange
from slam.datasets.registry import open_drive_log
from slam.odometry import Odometry, register_start
from slam.sim import simulate_drive
from slam.types import inv

pytestmark = pytest.mark.slow


@pytest.mark.parametrize(
    "route, sensor, frames, map_frames, checked, standing_error, started_error",
    [
        ("kitti06", "hdl64", "0:20", 0, 10, 0.3, 0.25),  # KITTI 06 starts at ~12 m/s
        ("kitti06", "hdl64-5hz", "0:40:2", 0, 10, 0.3, 0.25),
        # The training town at KITTI 00's frame 2240 (2.4 m/s): KISS-ICP's first registrations, against a local
        # map of a few scans, ran backwards and lost 3.6 m in 20 frames.
        ("kitti00", "hdl64", "2240:2300", 40, 60, 2.0, 0.5),
    ],
)
def test_a_drive_keeps_its_first_frames_in_place(
    tmp_path, shared_file, route, sensor, frames, map_frames, checked, standing_error, started_error
):
    shared_file(f"kitti/poses/{route[5:]}.txt")
    log_path = simulate_drive(route, sensor, 0, tmp_path / "log", FrameRange.parse(frames), progress=False)
    config = load_config(overrides={"odometry.start_map_frames": map_frames})
    log = open_drive_log(log_path, config.data)
    scans = [log[i] for i in range(len(log))]
    truth = inv(log.gt_poses[0]) @ log.gt_poses
    errors = {}
    for started in (False, True):
        count = map_frames or config.odometry.start_frames
        start = register_start(scans[:count], config.odometry, config.data) if started else None
        odometry = Odometry(config.odometry, config.data, start)
        poses = np.stack([odometry.register_frame(scan) for scan in scans])
        errors[started] = np.linalg.norm(poses[2:checked, :3, 3] - truth[2:checked, :3, 3], axis=1)
    assert errors[False].mean() > standing_error, errors  # standing start: the first frames sit behind the rest
    assert errors[True].max() < started_error, errors
