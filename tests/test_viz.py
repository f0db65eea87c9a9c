"""RerunVisualizer: write .rrd files headless and read them back with rerun's own reader."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from slam.config import VizConfig
from slam.types import se3
from slam.viz import RerunVisualizer, Visualizer, make_visualizer, parse_spec, recording_summary


@pytest.mark.parametrize(
    "spec, expected",
    [
        ("off", ("off", None)),
        ("", ("off", None)),
        (None, ("off", None)),
        ("spawn", ("spawn", None)),
        ("save:out/run.rrd", ("save", "out/run.rrd")),
        ("save out/run.rrd", ("save", "out/run.rrd")),
        ("out/run.rrd", ("save", "out/run.rrd")),
        ("connect", ("connect", None)),
        ("connect:10.0.0.2:9876", ("connect", "rerun+http://10.0.0.2:9876/proxy")),
        ("connect:rerun+http://host:1234/proxy", ("connect", "rerun+http://host:1234/proxy")),
    ],
)
def test_parse_spec(spec, expected):
    assert parse_spec(spec) == expected


@pytest.mark.parametrize("spec", ["bogus", "save:", "connect:", "run.txt"])
def test_bad_spec_is_a_clear_error(spec):
    with pytest.raises(ValueError, match="bad --rerun value"):
        make_visualizer(spec)


def test_off_never_imports_rerun():
    code = (
        "import sys; from slam.viz import make_visualizer; v = make_visualizer('off'); "
        "v.log_scalar('x', 1.0); v.close(); assert 'rerun' not in sys.modules, 'rerun imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
    assert type(make_visualizer("off")) is Visualizer


def _poses(count: int) -> np.ndarray:
    return np.stack([se3(translation=[2.0 * i, 0.5 * i, 0.0]) for i in range(count)])


def test_saved_recording_has_the_documented_entities(tmp_path):
    rng = np.random.default_rng(0)
    path = tmp_path / "nested" / "run.rrd"
    poses = _poses(6)
    config = VizConfig(scan_every=1, max_scan_points=500, map_voxel=2.0, max_particles=50, heading_arrows=10)
    with make_visualizer(f"save:{path}", config=config) as viz:
        assert isinstance(viz, RerunVisualizer)
        for i in range(3):
            viz.set_frame(i, 0.1 * i)
            viz.log_scan(rng.uniform(-20, 20, (2000, 3)), rng.integers(0, 64, 2000))
            viz.log_trajectory("odometry", poses[: i + 1])
            viz.log_trajectory("ground_truth", poses[: i + 1])
            viz.log_pose("estimate", poses[i])
            viz.log_scalar("fingerprint_distance", 0.3 * i)
            viz.log_scalar("error/position", 0.1 * i)
            viz.log_particles(rng.uniform(-5, 5, (200, 3)), rng.random(200))
        viz.log_map_cloud(rng.uniform(0, 40, (20000, 3)))
        viz.log_keyframes(poses[::2])
        viz.log_loops(poses[[0, 1, 2], :3, 3], poses[[3, 4, 5], :3, 3], np.array([True, False, True]))

    summary = recording_summary(path)
    assert summary["world/scan"]["rows"] == 3
    assert summary["world/scan"]["instances"] == 500  # strided to max_scan_points
    assert summary["world/loops/accepted"]["instances"] == 2
    assert summary["world/loops/rejected"]["instances"] == 1
    assert summary["world/keyframes"]["instances"] == 3
    assert summary["world/trajectory/odometry"]["rows"] == 3
    assert summary["world/trajectory/ground_truth"]["rows"] == 3
    assert summary["world/pose/estimate"]["rows"] == 3
    assert summary["world/particles"]["instances"] == 50
    assert summary["world/particles/heading"]["instances"] == 10
    assert summary["plots/fingerprint_distance"]["rows"] == 3
    assert summary["plots/error/position"]["rows"] == 3
    # 20 000 points in a 40 m cube on a 2 m voxel grid: at most 20^3 voxels, and far fewer than the input.
    assert summary["world/map"]["static"] == 1
    assert 1000 < summary["world/map"]["instances"] <= 8000

    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    assert reader.recordings()[0].application_id == "locnet-slam"
    # A blueprint is sent again whenever a new plot appears: the fullest one holds the world and both plots.
    layouts = []
    for blueprint in reader.blueprints():
        views = set()
        for chunk in reader.stream(store=blueprint):
            batch = chunk.to_record_batch()
            if "ViewBlueprint:class_identifier" in batch.schema.names:
                kind = batch.column("ViewBlueprint:class_identifier").to_pylist()[-1][0]
                views.add((kind, batch.column("ViewBlueprint:space_origin").to_pylist()[-1][0]))
        layouts.append(views)
    assert {
        ("3D", "world"),
        ("TimeSeries", "plots/fingerprint_distance"),
        ("TimeSeries", "plots/error/position"),
    } in layouts
    timelines = {
        name for chunk in reader.stream() if chunk.entity_path == "/world/scan" for name in chunk.timeline_names
    }
    assert {"frame", "time"} <= timelines


def test_scans_are_thinned_in_the_visualizer(tmp_path):
    path = tmp_path / "thin.rrd"
    with make_visualizer(str(path), config=VizConfig(scan_every=2)) as viz:
        for i in range(5):
            viz.set_frame(i, 1.7e9 + i)  # epoch stamps: a ROS-bag-like log
            viz.log_scan(np.random.default_rng(i).uniform(-5, 5, (100, 3)))
    assert recording_summary(path)["world/scan"]["rows"] == 3  # scans 0, 2, 4


def test_callers_that_thin_scans_themselves_are_not_thinned_twice(tmp_path):
    path = tmp_path / "caller_thinned.rrd"
    with make_visualizer(str(path), config=VizConfig(scan_every=5)) as viz:
        for i in range(0, 15, 5):  # the caller already logs every 5th frame only
            viz.set_frame(i, 0.1 * i)
            viz.log_scan(np.random.default_rng(i).uniform(-5, 5, (100, 3)))
    assert recording_summary(path)["world/scan"]["rows"] == 3


def test_loop_set_that_empties_is_cleared(tmp_path):
    path = tmp_path / "loops.rrd"
    positions = _poses(2)[:, :3, 3]
    with make_visualizer(str(path)) as viz:
        viz.set_frame(0, 0.0)
        viz.log_loops(positions[:1], positions[1:], np.array([False]))
        viz.set_frame(1, 0.1)
        viz.log_loops(positions[:1], positions[1:], np.array([True]))
    summary = recording_summary(path)
    assert summary["world/loops/rejected"]["rows"] == 2
    assert summary["world/loops/rejected"]["instances"] == 0
    assert summary["world/loops/accepted"]["instances"] == 1


def test_mismatched_loop_arrays_are_rejected(tmp_path):
    with make_visualizer(str(tmp_path / "bad.rrd")) as viz:
        with pytest.raises(ValueError, match="2 queries, 1 matches"):
            viz.log_loops(np.zeros((2, 3)), np.zeros((1, 3)), np.array([True, False]))


# --- `locnet-slam view MAP` -------------------------------------------------------------------------------


class _NoGraph:
    def save_g2o(self, path):
        path.write_text("# no graph in this test map\n")


@pytest.fixture
def small_map(tmp_path):
    from slam.config import PipelineConfig
    from slam.map_io import save_prior_map
    from slam.types import Keyframe, LoopClosure

    rng = np.random.default_rng(3)
    frame_poses = _poses(12)
    keyframes = [
        Keyframe(id=k, frame_index=2 * k, stamp=0.2 * k, pose=frame_poses[2 * k], fingerprint=rng.random(8),
                 submap=rng.uniform(-10, 10, (300, 3)))
        for k in range(6)
    ]  # fmt: skip
    loop = lambda q, m, ok: LoopClosure(q, m, 0.1, np.eye(4), 0.9 if ok else 0.1, 0.05, ok)  # noqa: E731
    path = save_prior_map(
        tmp_path / "map",
        keyframes=keyframes,
        graph=_NoGraph(),
        frame_poses=frame_poses,
        frame_stamps=0.1 * np.arange(12),
        loops=[loop(5, 0, True), loop(4, 1, True), loop(3, 0, False)],
        config=PipelineConfig(),
        fingerprint_method="test",
        weights_sha256=None,
    )
    return path


def test_view_writes_a_recording_of_the_map(tmp_path, small_map):
    from typer.testing import CliRunner

    from slam.cli import app

    rrd = tmp_path / "view.rrd"
    result = CliRunner().invoke(app, ["view", str(small_map), "--rerun", f"save:{rrd}", "--set", "viz.scan_every=4"])
    assert result.exit_code == 0, result.output
    summary = recording_summary(rrd)
    assert summary["world/trajectory/optimized"]["rows"] == 1
    assert summary["world/keyframes"]["instances"] == 6
    assert summary["world/loops/accepted"]["instances"] == 2
    assert summary["world/loops/rejected"]["instances"] == 1
    assert summary["world/pose/keyframe"]["rows"] == 6
    assert summary["world/scan"]["rows"] == 3  # keyframes at frames 0, 4, 8 (of 0, 2, ..., 10)
    assert summary["world/map"]["instances"] > 0


def test_view_defaults_to_a_file_in_the_map_without_a_display(monkeypatch, small_map):
    from typer.testing import CliRunner

    from slam.cli import app

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    result = CliRunner().invoke(app, ["view", str(small_map)])
    assert result.exit_code == 0, result.output
    assert recording_summary(small_map / "view.rrd")["world/keyframes"]["instances"] == 6


def test_view_of_a_missing_map_is_a_one_line_error(tmp_path):
    from typer.testing import CliRunner

    from slam.cli import app

    result = CliRunner().invoke(app, ["view", str(tmp_path / "nowhere"), "--rerun", f"save:{tmp_path / 'x.rrd'}"])
    assert result.exit_code == 2
    assert "no prior map here" in " ".join(result.output.split())  # rich wraps long lines
    assert "Traceback" not in result.output
