"""Fast tests of the benchmark harness, the peer runners' inputs and the per-stage bench's measuring pieces (the
benchmarks themselves run minutes: `locnet-slam bench`, tools/bench_*.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from slam.benchmarks import harness, peers, stages
from slam.config import PipelineConfig, load_config
from slam.mapping import MappingResult
from slam.relocalization import CONVERGED, SEARCHING, TRACKING, RelocResult, summarize
from slam.types import Keyframe, LoopClosure, inv, se2_to_se3


@pytest.fixture(scope="module")
def tiny_log(tmp_path_factory):
    """Eight simulated VLP-16 frames of the town at 10 Hz, through the harness's log cache."""
    logs = tmp_path_factory.mktemp("logs")
    return logs, harness.simulated_log(logs, "town", "0:8", load_config(), sensor="vlp16")


def test_simulated_log_is_cached_and_reused(tiny_log, monkeypatch):
    logs, log = tiny_log
    assert len(log) == 8 and log.gt_poses.shape == (8, 4, 4)
    assert Path(log.path).is_relative_to(harness.log_folder(logs, "town", "0:8", sensor="vlp16"))
    monkeypatch.setattr(harness, "simulate_drive", lambda *a, **k: pytest.fail("simulated again"))
    again = harness.simulated_log(logs, "town", "0:8", load_config(), sensor="vlp16")
    assert len(again) == 8
    harness.read_into_page_cache(logs)  # reads every file without error


def test_odometry_only_baseline_poses_deltas_and_times(tiny_log):
    _, log = tiny_log
    run = harness.odometry_only(log, load_config())
    assert run.poses.shape == (8, 4, 4) and np.allclose(run.poses[0], np.eye(4))
    assert np.allclose(run.deltas[0], np.eye(4))
    for i in range(1, 8):
        assert np.allclose(run.deltas[i], inv(run.poses[i - 1]) @ run.poses[i])
    assert len(run.frame_ms) == 8 and np.all(run.frame_ms > 0)
    assert run.hz == pytest.approx(8 / run.seconds) and run.seconds >= run.frame_ms.sum() / 1e3
    # Poses in the stamp's frame, not scattered: within a metre of the ~8 m driven (VLP-16 starts coarse).
    ate, _ = harness.trajectory_figures(log.gt_poses, run.poses)
    assert ate < 1.0


def test_peak_rss_sees_a_temporary_allocation():
    result, peak = harness.peak_rss(lambda: float(np.ones(160 * 2**20 // 8).sum()))  # 160 MiB, freed on return
    after = harness.rss_mib()
    assert result == 160 * 2**20 // 8
    # Against the RSS after the call, not before it: what an earlier test left (garbage, file pages the kernel
    # may reclaim) can shrink RSS before the high-water mark is reset and hide part of the allocation.
    assert peak >= after + 120
    assert harness.peak_rss_mib() >= peak


def test_true_loop_gate_against_the_ground_truth_relative_pose():
    truth = np.stack([se2_to_se3(0, 0, 0), se2_to_se3(10, 1, 0.3), se2_to_se3(3, -2, 2.0)])
    exact = inv(truth[0]) @ truth[1]
    assert harness.loop_error(truth, (0, 1, exact)) == pytest.approx((0.0, 0.0), abs=1e-9)
    assert harness.is_true_loop(truth, (0, 1, exact))
    assert harness.is_true_loop(truth, (0, 1, se2_to_se3(0.45, 0, 0) @ exact))  # 0.45 m: inside the gate
    assert not harness.is_true_loop(truth, (0, 1, se2_to_se3(0.6, 0, 0) @ exact))
    assert not harness.is_true_loop(truth, (0, 1, exact @ se2_to_se3(0, 0, np.radians(3))))
    translation, rotation = harness.loop_error(truth, (0, 1, exact @ se2_to_se3(0, 0, np.radians(3))))
    assert translation == pytest.approx(0.0, abs=1e-9) and rotation == pytest.approx(3.0)
    loops = [(0, 1, exact), (1, 0, exact), (2, 1, inv(truth[2]) @ truth[1])]  # the second is reversed: false
    assert harness.count_true_loops(truth, loops) == 2


def _square_drive(again: int) -> np.ndarray:
    """A 100 m square at 1 m per frame (10 m/s at 10 Hz), then ``again`` metres along its first side once more."""
    sides = [(np.arange(100.0), np.zeros(100), 0.0), (np.full(100, 100.0), np.arange(100.0), np.pi / 2),
             (100.0 - np.arange(100.0), np.full(100, 100.0), np.pi), (np.zeros(100), 100.0 - np.arange(100.0), -np.pi / 2),
             (np.arange(float(again)), np.zeros(again), 0.0)]  # fmt: skip
    return np.stack([se2_to_se3(x, y, yaw) for xs, ys, yaw in sides for x, y in zip(xs, ys)])


def test_revisit_stretches_and_which_loops_close_them():
    truth = _square_drive(again=60)
    (first, last), *others = harness.revisit_stretches(truth)
    assert not others and 396 <= first <= 400 and last == 459  # frames 400-459 drive frames 0-59 again
    assert harness.revisit_stretches(_square_drive(again=10)) == []  # 12 m along an old street: too short
    true_loop = (30, 430, inv(truth[30]) @ truth[430])
    assert harness.closed_stretches(truth, [true_loop], [(first, last)]) == [True]
    assert harness.closed_stretches(truth, [(430, 30, inv(truth[430]) @ truth[30])], [(first, last)]) == [True]
    wrong = (30, 430, se2_to_se3(2.0, 0, 0) @ true_loop[2])  # 2 m off the truth: a false loop closes nothing
    elsewhere = (10, 200, inv(truth[10]) @ truth[200])  # true, but not inside the stretch
    assert harness.closed_stretches(truth, [wrong, elsewhere], [(first, last)]) == [False]


def test_mapping_loops_are_frame_pairs_of_the_accepted_loops():
    keyframe = lambda i, frame: Keyframe(i, frame, 0.1 * frame, np.eye(4), np.zeros(2), np.zeros((1, 3)))  # noqa: E731
    T = se2_to_se3(1.0, 0.0, 0.0)
    loops = [LoopClosure(2, 0, 0.1, T, 0.9, 0.1, True), LoopClosure(2, 1, 0.2, T, 0.1, 1.0, False)]
    result = MappingResult(3, [keyframe(0, 0), keyframe(1, 40), keyframe(2, 90)], loops, np.eye(4)[None],
                           np.eye(4)[None], [], 1.0, {})  # fmt: skip
    (match, query, match_T_query), *rest = harness.mapping_loops(result)
    assert (match, query) == (0, 90) and match_T_query is T and not rest


def test_ground_truth_at_an_instant_of_the_sweep():
    # 10 m/s along x while turning at 1 rad/s, frames every 0.1 s: the constant-velocity motion between frames.
    stamps = 0.1 * np.arange(4)
    truth = np.stack([se2_to_se3(0, 0, 0), se2_to_se3(1, 0, 0.1), se2_to_se3(2, 0.1, 0.2), se2_to_se3(3, 0.3, 0.3)])
    at_stamp = harness.ground_truth_at(truth, stamps, np.zeros(4))
    assert np.allclose(at_stamp, truth)
    halfway = harness.ground_truth_at(truth, stamps, np.full(4, 0.05))
    step = inv(truth[0]) @ truth[1]
    assert halfway[0][:3, 3] == pytest.approx(0.5 * step[:3, 3])
    assert np.arctan2(halfway[0][1, 0], halfway[0][0, 0]) == pytest.approx(0.05)
    # At a whole period the pose is the next frame's; the last frame continues its predecessor's motion.
    whole = harness.ground_truth_at(truth, stamps, np.full(4, 0.1))
    assert np.allclose(whole[:3], truth[1:])
    assert np.allclose(whole[3], truth[3] @ (inv(truth[2]) @ truth[3]))


def test_peer_dataset_gives_the_frames_points_and_times(tiny_log):
    _, log = tiny_log
    with_times, without = peers.PeerDataset(log, times=True), peers.PeerDataset(log, times=False)
    frame = log[3]
    points, times = with_times[3]
    assert np.array_equal(points, frame.points) and np.array_equal(times, frame.times)
    assert with_times.stamps[3] == frame.stamp and with_times.sweep_ends[3] == pytest.approx(frame.times.max())
    points, times = without[3]
    assert np.array_equal(points, frame.points) and len(times) == 0 and without.sweep_ends[3] == 0.0
    for i in range(len(log)):
        with_times[i], without[i]
    # Without times the truth is at the stamps; with times at each sweep's last point, ~0.1 s later.
    assert np.allclose(without.truth(), log.gt_poses)
    later = with_times.truth()
    expected = harness.ground_truth_at(log.gt_poses, with_times.stamps, with_times.sweep_ends)
    assert np.allclose(later, expected) and 0.09 < with_times.sweep_ends.min() < 0.1


def test_kiss_icp_peer_runs_its_pipeline_on_the_frames(tiny_log):
    _, log = tiny_log
    run = peers.kiss_icp(log)
    assert run.poses.shape == (8, 4, 4) and np.allclose(run.poses[0], np.eye(4))
    assert run.loops is None and run.true_loops is None and run.hz > 0 and run.cpu_seconds > 0
    assert "per-point times" in run.deskew and "loader" in run.loader
    ate, _ = harness.trajectory_figures(run.truth, run.poses)
    assert ate < 1.0


def test_relocalization_summary_counts_success_from_the_first_convergence():
    truth = np.stack([se2_to_se3(float(i), 0, 0) for i in range(6)])
    poses = truth.copy()
    poses[0] = se2_to_se3(30, 5, 1)  # searching: far off, before convergence
    poses[3] = truth[3] @ se2_to_se3(0.05, 0, np.radians(0.5))  # tracked, 0.5 deg off: fine by 1 m / 2 deg only
    statuses = [SEARCHING, SEARCHING, CONVERGED, TRACKING, TRACKING, TRACKING]
    result = RelocResult(None, np.arange(6), statuses, poses, 0.1 * np.arange(6), *[np.zeros(6)] * 3, np.zeros(2),
                         np.arange(6.0), gt_poses=truth, map_consistent_gt_poses=truth)  # fmt: skip
    summary = summarize(result, 1.0)
    assert summary["map_consistent_held_after_convergence"] is True
    assert summary["map_consistent_share_below_0.1m_0.2deg_3d"] == pytest.approx(3 / 4)
    poses[5] = truth[5] @ se2_to_se3(1.5, 0, 0)  # a tracked frame 1.5 m off: not held to the end
    assert summarize(result, 1.0)["map_consistent_held_after_convergence"] is False


def test_index_scaling_exact_backends_agree_with_brute_force():
    rng = np.random.default_rng(1)
    real, queries = rng.normal(size=(80, 20)).astype(np.float32), rng.normal(size=(25, 20)).astype(np.float32)
    section = stages.index_scaling(real, (1000,), queries, k=3)
    rows = {row[1]: row for row in section.rows}
    assert "numpy brute force (baseline)" in rows and "scipy cKDTree" in rows
    assert rows["numpy brute force (baseline)"][6] == "1.00"
    for name, row in rows.items():
        assert float(row[4]) > 0 and float(row[3]) > 0  # a measured latency and size
        if "IVF" not in name:  # exact searches find brute force's nearest every time
            assert row[7] == "1.000", name


def test_isam2_updates_time_every_keyframe_and_the_loops():
    poses = np.stack([se2_to_se3(2.0 * i, 0.1 * np.sin(i), 0.01 * i) for i in range(45)])
    plain, with_loop = stages.isam2_updates(poses, PipelineConfig().finalize(), loop_every=20)
    assert len(plain) + len(with_loop) == 45 and len(with_loop) == 2  # keyframes 20 and 40
    assert np.all(plain > 0) and np.all(with_loop > 0)


def test_report_is_markdown_and_written_whole(tmp_path):
    section = stages.Section("stages", ["stage", "median ms"], note="baseline: KISS-ICP")
    section.add("representation", 1.5)
    out = tmp_path / "bench.md"
    stages.write_report(out, "# bench", [section])
    text = out.read_text()
    assert text.startswith("# bench") and "| stage | median ms |\n|---|---|\n| representation | 1.5 |" in text
    assert [p.name for p in tmp_path.iterdir()] == ["bench.md"]  # no temporary left behind
    assert "load average" in harness.load_average()


def test_bench_command_runs_the_stage_bench_module(monkeypatch, tmp_path):
    from slam.cli import app

    calls = []
    monkeypatch.setattr(stages, "run", lambda quick, out, console: calls.append((quick, out)))
    result = CliRunner().invoke(app, ["bench", "--quick", "--out", str(tmp_path / "b.md")])
    assert result.exit_code == 0, result.output
    assert calls == [(True, tmp_path / "b.md")]
    help_text = CliRunner().invoke(app, ["bench", "--help"])
    assert help_text.exit_code == 0 and "--quick" in help_text.output
