"""The start repair (``slam.start_repair``): the first frames of a drive registered again against the keyframes of
its next seconds, and the chain re-expressed so that its first frame stays."""

import numpy as np
import pytest

from slam.config import load_config
from slam.datasets.base import FrameRange
from slam.datasets.registry import open_drive_log
from slam.fingerprints import load_fingerprinter
from slam.mapping import MappingPipeline
from slam.sim import simulate_drive
from slam.start_repair import reanchored
from slam.types import inv, se2_to_se3


def test_the_first_frame_stays_and_every_other_pose_moves_with_it():
    poses = np.stack([se2_to_se3(x, 0.0, 0.1 * x) for x in (0.0, 1.0, 2.0, 3.0)])
    repaired = {0: se2_to_se3(-1.5, 0.2, 0.0), 1: se2_to_se3(-0.4, 0.2, 0.1)}  # the start was 1.5 m off
    out, correction = reanchored(poses, repaired, first=0)
    np.testing.assert_allclose(out[0], poses[0], atol=1e-12)
    np.testing.assert_allclose(correction, poses[0] @ inv(repaired[0]), atol=1e-12)
    np.testing.assert_allclose(out[1], correction @ repaired[1], atol=1e-12)
    # The frames after the start keep their relative poses, and where they lie against the repaired start.
    np.testing.assert_allclose(inv(out[2]) @ out[3], inv(poses[2]) @ poses[3], atol=1e-12)
    np.testing.assert_allclose(inv(out[0]) @ out[3], inv(repaired[0]) @ poses[3], atol=1e-12)
    unchanged, identity = reanchored(poses, {2: se2_to_se3(2.1, 0.0, 0.2)}, first=0)
    np.testing.assert_allclose(identity, np.eye(4))
    np.testing.assert_allclose(unchanged[[0, 1, 3]], poses[[0, 1, 3]])


@pytest.mark.slow
def test_a_start_that_slid_is_put_back_where_the_drive_later_saw_it(tmp_path, shared_file):
    # The training town at KITTI 00's frame 2240 (2.4 m/s past little structure): KISS-ICP's first registrations,
    # against a local map of a few scans, run backwards and lose 3.6 m in 20 frames (docs/benchmarks.md).
    shared_file("kitti/poses/00.txt")
    log_path = simulate_drive("kitti00", "hdl64", 0, tmp_path / "log", FrameRange.parse("2240:2360"), progress=False)
    fingerprinter = load_fingerprinter("fast-histogram")
    errors, repairs = {}, {}
    for seconds in (0.0, 4.0):
        config = load_config(overrides={"start_repair.seconds": seconds})
        log = open_drive_log(log_path, config.data)
        pipeline = MappingPipeline(log, config, fingerprinter)
        result = pipeline.run()
        truth = inv(log.gt_poses[0]) @ log.gt_poses
        # Each of the first 20 frames against frame 60, where the odometry has long settled: the start's offset.
        relative = [np.linalg.norm((inv(inv(truth[60]) @ truth[i]) @ inv(result.poses[60]) @ result.poses[i])[:3, 3])
                    for i in range(20)]  # fmt: skip
        errors[seconds], repairs[seconds] = max(relative), pipeline.mapper.start_repairs
        np.testing.assert_allclose(result.poses[0], np.eye(4), atol=1e-9)  # the first frame stays the origin
    assert repairs[0.0] == 0 and repairs[4.0] >= 30  # frames within 4 s at 10 Hz: 41
    assert errors[0.0] > 2.0, errors  # without the repair the start lies metres off the rest
    assert errors[4.0] < 0.5, errors


@pytest.mark.slow
def test_a_start_that_did_not_slide_is_left_alone(tmp_path, shared_file):
    # KITTI 06 starts at ~12 m/s between buildings: the odometry's start is right, and registering it again would
    # only swap its poses for ones with the registration's own error (the 0.15 m median-shift gate).
    shared_file("kitti/poses/06.txt")
    log_path = simulate_drive("kitti06", "hdl64", 0, tmp_path / "log", FrameRange.parse("0:120"), progress=False)
    config = load_config(overrides={"start_repair.seconds": 4.0})
    pipeline = MappingPipeline(open_drive_log(log_path, config.data), config, load_fingerprinter("fast-histogram"))
    pipeline.run()
    assert pipeline.mapper.start_repairs == 0
