"""Mapping under trouble: perceptual aliasing (a world of identical blocks) must not put a false loop into
the graph; featureless stretches and dropped frames are reported as warnings and the run goes on."""

import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from slam.config import load_config
from slam.datasets.base import FrameRange
from slam.datasets.registry import open_drive_log
from slam.fingerprints import load_fingerprinter
from slam.mapping import MappingPipeline
from slam.run_reports import write_mapping_report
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
    # One period back is a candidate, whatever the fingerprint distance: verification alone must refuse it.
    config = load_config(overrides={"loops.exclude_recent_distance": 20.0, "loops.max_fingerprint_distance": 1e6})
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
def town_log(simulated_log) -> Path:
    return simulated_log("0:36")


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
    assert featureless == [w for w in featureless if w.startswith("frames 10-13:")] and len(featureless) == 1, (
        result.warnings
    )
    gaps = [w for w in result.warnings if "dropped frames" in w]
    assert len(gaps) == 1 and gaps[0].startswith("frame 22: 0.60 s after frame 21"), result.warnings
    # The odometry lags on the featureless scans, then catches up: jump warnings there. Across the gap the
    # constant-velocity guess covers one frame period of the six: registered again from the last good velocity
    # over the real interval. Nothing about the healthy frames.
    rescued = [w for w in result.warnings if "odometry rescued" in w]
    assert any(w.startswith("frame 22:") and "last good velocity" in w for w in rescued), result.warnings
    others = [w for w in result.warnings if w not in featureless + gaps]
    assert all("odometry jumped" in w or "registration failed" in w or "odometry rescued" in w for w in others), others
    assert {int(re.match(r"frames? (\d+)", w).group(1)) for w in others} <= {10, 11, 12, 13, 14, 15, 22, 23}, others


def test_odometry_jumps_are_reported_with_their_frames(tmp_path):
    log_path = simulate_drive("town", "vlp16", 0, tmp_path / "log", FrameRange.parse("0:80:2"), seed=0, progress=False)
    sequence = log_path / "sequences" / "00"
    scans = [sequence / "velodyne" / f"{k:06d}.bin" for k in range(40)]
    fields = [sequence / "fields" / f"{k:06d}.npz" for k in range(40)]
    # Spliced log: frames 25-27 cut out, the later scans moved up and the stamps left without a gap, so the
    # scene jumps 6 m more than the constant-velocity guess between frames 24 and 25.
    for k in range(25, 37):
        shutil.copy(scans[k + 3], scans[k])
        shutil.copy(fields[k + 3], fields[k])
    for k in range(37, 40):
        scans[k].unlink()
        fields[k].unlink()
    np.savetxt(sequence / "times.txt", np.loadtxt(sequence / "times.txt")[:37])
    poses = (log_path / "poses" / "00.txt").read_text().splitlines()
    (log_path / "poses" / "00.txt").write_text("\n".join(poses[:25] + poses[28:]) + "\n")
    shutil.copy(scans[12], scans[10])  # a scan from 4 m further on: KISS-ICP follows it there and back
    shutil.copy(fields[12], fields[10])
    config = load_config()
    result = MappingPipeline(open_drive_log(log_path, config.data), config, load_fingerprinter("fast-histogram")).run()

    assert result.frames == 37 and len(result.poses) == 37  # the run went on to the end
    jumps = [w for w in result.warnings if "odometry jumped" in w or "registration failed" in w]
    rescued = [w for w in result.warnings if "odometry rescued" in w]
    assert jumps + rescued == result.warnings, result.warnings  # nothing else, and nothing about the healthy frames
    # The foreign scan at frame 10, and the frames after it whose deskew used the jump's velocity.
    first_frames = [tuple(map(int, re.match(r"frames? (\d+)(?:-(\d+))?:", w).groups(default="-1"))) for w in jumps]
    assert any(first == 10 for first, _ in first_frames), jumps
    # At the splice KISS-ICP alone stays put (most of the scan lands away from the previous one); registered
    # again from other guesses, the odometry follows the scene, and the 6 m leap in 0.2 s is a jump. The frames
    # after the foreign scan may be rescued too: their constant-velocity guess repeats its leap.
    rescued_frames = [int(re.match(r"frames? (\d+)", w).group(1)) for w in rescued]
    assert 25 in rescued_frames and all(f == 25 or 10 <= f <= 14 for f in rescued_frames), rescued
    assert any(re.match(r"frames? 25\b", w) and "odometry jumped" in w for w in jumps), jumps
    assert all(first == 25 or 10 <= first and last <= 14 for first, last in first_frames), jumps
    report = write_mapping_report(tmp_path / "report", result, None).read_text()
    assert "## Warnings" in report and all(f"- {w}" in report for w in result.warnings), report
