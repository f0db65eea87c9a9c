"""The odometry starts with the drive's motion (``start_motion``): a drive that starts at speed is registered
without the offset that KISS-ICP's standing start leaves between its first frames and the rest."""

import numpy as np
import pytest

from slam.config import load_config
from slam.datasets.base import FrameRange
from slam.datasets.registry import open_drive_log
from slam.odometry import Odometry, start_motion
from slam.sim import simulate_drive
from slam.types import inv

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("sensor, frames", [("hdl64", "0:20"), ("hdl64-5hz", "0:40:2")])
def test_a_drive_that_starts_at_speed_keeps_its_first_frames_in_place(tmp_path, shared_file, sensor, frames):
    shared_file("kitti/poses/06.txt")  # KITTI 06 starts at ~12 m/s
    log_path = simulate_drive("kitti06", sensor, 0, tmp_path / "log", FrameRange.parse(frames), progress=False)
    config = load_config()
    log = open_drive_log(log_path, config.data)
    scans = [log[i] for i in range(len(log))]
    truth = inv(log.gt_poses[0]) @ log.gt_poses
    errors = {}
    for started in (False, True):
        motion = start_motion(scans[: config.odometry.start_frames], config.odometry, config.data) if started else None
        odometry = Odometry(config.odometry, config.data, initial_motion=motion)
        poses = np.stack([odometry.register_frame(scan) for scan in scans])
        errors[started] = np.linalg.norm(poses[2:10, :3, 3] - truth[2:10, :3, 3], axis=1)
    assert errors[False].mean() > 0.3, errors  # standing start: the first frames sit behind the rest
    assert errors[True].max() < 0.25, errors
