"""Mapping under trouble: perceptual aliasing (a world of identical blocks) must not put a false loop into
the graph; featureless stretches and dropped frames are reported as warnings and the run goes on."""

import shutil
from pathlib import Path

import numpy as np
import pytest

from locnet.inference import load_fingerprinter
from slam.config import load_config
from slam.datasets.base import FrameRange
from slam.datasets.registry import open_drive_log
from slam.mapping import MappingPipeline
from slam.sim import simulate_drive
from slam.types import inv, pose_error

pytestmark = pytest.mark.slow

PERIOD = 25.0  # m: the world repeats itself every 25 m along the street


def straight_route(path: Path, length: float, spacing: float) -> Path:
    x = np.arange(0.0, length, spacing)
    n = len(x)
    rows = np.column_stack([np.arange(n) * 0.1, x, np.zeros(n), np.full(n, 1.73), np.zeros((n, 3)), np.ones(n)])
    np.savetxt(path, rows, fmt="%.6f")
    return path


def test_identical_blocks_get_no_false_loop(tmp_path):
    route = straight_route(tmp_path / "straight.tum", 75.0, 1.5)
    log_path = simulate_drive(str(route), "vlp16", 0, tmp_path / "log", seed=1, progress=False, repeat=PERIOD)
    config = load_config(overrides={"loops.exclude_recent_distance": 20.0})  # one period back is a candidate
    log = open_drive_log(log_path, config.data)
    result = MappingPipeline(log, config, load_fingerprinter("locnet")).run()

    gt = inv(log.gt_poses[0]) @ log.gt_poses
    aliased = 0
    for loop in result.loops:
        query, match = (result.keyframes[k].frame_index for k in (loop.query, loop.match))
        truth = inv(gt[match]) @ gt[query]
        aliased += np.linalg.norm(truth[:3, 3]) > PERIOD / 2
        if loop.accepted:
            error_m, error_rad = pose_error(truth, loop.match_T_query)
            assert error_m < 0.5 and np.degrees(error_rad) < 2.0, f"false loop {query} -> {match}: {error_m:.2f} m"
    assert aliased > 0, "no candidate one period away: the test did not exercise aliasing"
    assert result.metrics["ate_m"] <= result.metrics["ate_odometry_m"] + 0.05, result.metrics


@pytest.fixture(scope="module")
def town_log(tmp_path_factory) -> Path:
    return simulate_drive("town", "vlp16", 0, tmp_path_factory.mktemp("log") / "log", FrameRange.parse("0:36"),
                          seed=0, progress=False)  # fmt: skip


def test_featureless_stretch_and_dropped_frames_are_reported(town_log, tmp_path):
    log_path = tmp_path / "troubled"
    shutil.copytree(town_log, log_path)
    velodyne = log_path / "sequences" / "00" / "velodyne"
    for index in range(10, 14):  # only the ground is left: nothing pins the motion along the road
        scan = velodyne / f"{index:06d}.bin"
        raw = np.fromfile(scan, dtype=np.float32).reshape(-1, 4)
        raw[raw[:, 2] >= -1.4] = np.nan  # keep the fields file's point count; non-finite points are dropped
        raw.tofile(scan)
    for index in range(22, 27):  # dropped frames: a 0.6 s, ~6 m gap
        (velodyne / f"{index:06d}.bin").unlink()
    config = load_config()
    log = open_drive_log(log_path, config.data)
    result = MappingPipeline(log, config, load_fingerprinter("fast-histogram")).run()

    assert result.frames == 31 and len(result.poses) == 31  # the run went on to the end
    featureless = [w for w in result.warnings if "featureless" in w]
    assert featureless == [w for w in featureless if w.startswith("frames 10-13:")] and len(featureless) == 1, result.warnings
    gaps = [w for w in result.warnings if "dropped frames" in w]
    assert len(gaps) == 1 and gaps[0].startswith("frame 22: 0.60 s after frame 21"), result.warnings
    assert len(result.warnings) == 2, result.warnings  # and nothing about the healthy frames
