"""End to end: a short simulated drive around a block, mapped into a prior map with loop closures."""

import json
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from slam.cli import app
from slam.config import load_config
from slam.datasets.base import FrameRange
from slam.datasets.registry import open_drive_log
from slam.datasets.scans import iter_frames
from slam.fingerprints import load_fingerprinter
from slam.map_io import load_prior_map
from slam.mapping import Mapper, MappingPipeline, log_start
from slam.odometry import Odometry, deskew_scan, scaled_motion
from slam.relocalization import CONVERGED, TRACKING
from slam.sim import simulate_drive
from slam.types import inv, pose_error, transform_points

pytestmark = pytest.mark.slow

MAP_FILES = {
    "manifest.json", "graph.g2o", "keyframes.npz", "fingerprints.npy", "submaps/points.npy", "submaps/offsets.npy",
    "submaps/normals.npy", "map.ply", "poses_kitti.txt", "poses_tum.txt", "loops.csv", "loops_rejected.csv", "config.yaml",
    "sessions/0/poses_kitti.txt", "sessions/0/poses_tum.txt",
}  # fmt: skip


def block_route(path: Path, width: float = 36.0, height: float = 24.0, corner: float = 6.0, laps: float = 1.3) -> Path:
    """A TUM trajectory once around a rounded block and some way around again (the revisit)."""

    def arc(cx, cy, a0):
        return [(cx + corner * np.cos(a0 + a), cy + corner * np.sin(a0 + a)) for a in np.linspace(0, np.pi / 2, 12)]

    polyline = np.array(
        arc(width - corner, corner, -np.pi / 2) + arc(width - corner, height - corner, 0)
        + arc(corner, height - corner, np.pi / 2) + arc(corner, corner, np.pi)
    )  # fmt: skip
    polyline = np.vstack([polyline, polyline[:1]])
    s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(polyline, axis=0), axis=1))])
    along = np.arange(0, laps * s[-1], 1.0) % s[-1]
    xy = np.column_stack([np.interp(along, s, polyline[:, k]) for k in range(2)])
    yaw = np.unwrap(np.arctan2(*np.gradient(xy, axis=0)[:, ::-1].T))
    quat = Rotation.from_euler("z", yaw[:, None]).as_quat()
    np.savetxt(path, np.column_stack([np.arange(len(xy)) / 10.0, xy, np.full(len(xy), 1.73), quat]), fmt="%.6f")
    return path


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("drive")
    route = block_route(folder / "block.tum")
    # The first 30 frames only: loop precision and ATE are the bench's job (tools/bench_mapping.py); this
    # checks the format. (KISS-ICP drifts badly in the sparse world around this custom route.)
    return simulate_drive(
        str(route), "vlp16", 0, folder / "log", FrameRange.parse("0:30"), seed=3, progress=False, frame_spacing=1.5
    )


@pytest.fixture(scope="module")
def mapped(drive, tmp_path_factory):
    config = load_config()
    log = open_drive_log(drive, config.data)
    out = tmp_path_factory.mktemp("maps") / "block"
    result = MappingPipeline(log, config, load_fingerprinter("fast-histogram"), out=out).run()
    return log, result, out


def test_map_has_every_file(mapped):
    log, result, out = mapped
    files = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
    assert files == MAP_FILES
    prior = load_prior_map(out)
    assert len(prior) == len(result.keyframes) > 5
    assert prior.fingerprint_method == "fast-histogram" and prior.weights_sha256 is None
    assert len(prior.frame_poses) == len(log) == result.frames
    np.testing.assert_allclose(prior.frame_poses[0], np.eye(4), atol=1e-6)
    assert len(prior.map_cloud) > 1000
    assert len(prior.loops) == result.loops_accepted
    assert np.isfinite(result.metrics["ate_m"])
    # The map quality without ground truth goes into the manifest as the result holds it.
    assert prior.manifest["quality"] == json.loads(json.dumps(result.quality.summary()))


def python_api_example(folder: Path) -> str:
    """The code of docs/python-api.md, reading its scans from ``folder``."""
    text = (Path(__file__).resolve().parents[1] / "docs" / "python-api.md").read_text()
    code = "\n".join(re.findall(r"```python\n(.*?)```", text, flags=re.S))
    example_folder = 'Path("logs/town_s0/sequences/00")'
    assert example_folder in code
    return code.replace(example_folder, f"Path({str(folder)!r})")


def test_the_python_api_example_maps_and_relocalizes_from_plain_scans(drive, capsys):
    namespace: dict = {}
    exec(compile(python_api_example(drive / "sequences" / "00"), "docs/python-api.md", "exec"), namespace)
    result, states = namespace["result"], namespace["states"]
    assert result.frames == len(states) == 30 and len(result.keyframes) > 5
    assert "relocalized:" in capsys.readouterr().out
    # The same scans, relocalized in their own map: found, then tracked where the map put them.
    tracked = [i for i, state in enumerate(states) if state.status in (CONVERGED, TRACKING)]
    assert len(tracked) > 10, [state.status for state in states]
    errors = [pose_error(result.poses[i], states[i].pose)[0] for i in tracked]
    assert max(errors) < 0.3, np.round(errors, 2)


def test_cli_writes_a_map_and_refuses_foreign_folders(drive, tmp_path):
    runner = CliRunner()
    out = tmp_path / "cli_map"
    args = ["map", str(drive), "--out", str(out), "--frames", "0:15", "--method", "fast-histogram"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert (out / "manifest.json").is_file() and (out / "config.yaml").is_file()
    assert load_prior_map(out).manifest["created"]["frame_range"] == "0:15:"

    again = runner.invoke(app, args)
    assert again.exit_code != 0 and "already exists" in again.output
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    refused = runner.invoke(
        app, ["map", str(drive), "--out", str(foreign), "--method", "fast-histogram", "--overwrite"]
    )
    assert refused.exit_code != 0 and "not a prior map" in refused.output
    assert (foreign / "notes.txt").read_text() == "keep me"


def test_cli_maps_with_the_default_fingerprint_and_records_it(drive, tmp_path):
    out = tmp_path / "default_method"
    result = CliRunner().invoke(app, ["map", str(drive), "--out", str(out), "--frames", "0:12"])
    assert result.exit_code == 0, result.output
    prior = load_prior_map(out)
    default = load_fingerprinter()
    assert prior.fingerprint_method == load_config().map.fingerprint_method == default.method == "locnet++rerank"
    assert prior.manifest["fingerprint"]["dim"] == default.dim == prior.fingerprints.shape[1]
    assert prior.weights_sha256 == default.weights_sha256


def test_a_reranked_fingerprint_maps_and_relocalizes_through_the_cli(drive, tmp_path):
    """locnet++rerank stores LocNet++'s values and the Scan Context grid per keyframe; relocalize takes the method
    from the map and ranks the map's fingerprints by the blended distance."""
    out, reloc = tmp_path / "reranked", tmp_path / "reloc"
    result = CliRunner().invoke(app, ["map", str(drive), "--out", str(out), "--frames", "0:20", "--method", "locnet++rerank"])  # fmt: skip
    assert result.exit_code == 0, result.output
    prior = load_prior_map(out)
    reranked = load_fingerprinter("locnet++rerank")
    assert prior.fingerprint_method == "locnet++rerank" and prior.fingerprints.shape[1] == reranked.dim
    result = CliRunner().invoke(app, ["relocalize", str(drive), "--map", str(out), "--out", str(reloc), "--frames", "0:20"])  # fmt: skip
    assert result.exit_code == 0, result.output
    summary = json.loads((reloc / "summary.json").read_text())
    assert summary["verdict"] == "localized" and summary["tracking_share"] > 0.8, summary


def test_odometry_poses_refer_to_the_scan_stamp(tmp_path):
    """Regression: KISS-ICP's own deskew expresses each scan (and pose) at its sweep's last point, 0.1 s
    after the stamp the ground truth and the simulator use; through a 90 deg corner that alone put the
    relative pose of two keyframes ~1 m off, and every loop closed on such poses with it."""
    config = load_config()
    corner = FrameRange.parse("190:240:2")  # the town's first 90 deg corner at 20 m/s: the shift is 2 m
    log = open_drive_log(
        simulate_drive("town", "vlp16", 0, tmp_path / "log", corner, seed=0, progress=False), config.data
    )
    odometry = Odometry(config.odometry, config.data)
    poses = np.stack([odometry.register_frame(log[i]) for i in range(len(log))])
    gt = log.gt_poses
    # Frames 0-1 have no velocity yet to deskew with; from frame 2 on, relative poses follow the truth
    # up to odometry drift (~1 % here).
    errors = [pose_error(inv(gt[2]) @ gt[i], inv(poses[2]) @ poses[i])[0] for i in range(3, len(log))]
    assert len(log) > 20 and max(errors) < 0.8, np.round(errors, 2)  # KISS-ICP deskew: up to 3.9 m


def test_deskew_moves_each_point_by_its_share_of_the_motion():
    rng = np.random.default_rng(4)
    points, times = rng.uniform(-30, 30, (500, 3)), rng.uniform(0.0, 0.1, 500)
    motion = np.eye(4)
    motion[:3, :3] = Rotation.from_rotvec([0.02, -0.01, 0.3]).as_matrix()
    motion[:3, 3] = [1.4, 0.1, -0.05]
    deskewed = deskew_scan(points, times, motion, 0.1, reference=0.05)
    expected = [transform_points(scaled_motion(motion, (t - 0.05) / 0.1), p[None])[0] for p, t in zip(points, times)]
    assert np.allclose(deskewed, expected, atol=1e-9)
    assert np.allclose(deskew_scan(points, times, np.eye(4), 0.1), points)
    # the point fired at the reference instant stays put; one a full period later moves by the whole motion
    at = deskew_scan(points[:2], np.array([0.05, 0.15]), motion, 0.1, reference=0.05)
    assert np.allclose(at[0], points[0]) and np.allclose(at[1], transform_points(motion, points[1:2])[0])


def test_frame_loops_run_with_one_blas_and_one_torch_thread():
    # Idle OpenBLAS / torch threads spin-wait on the cores KISS-ICP's TBB threads need (slam/threads.py).
    import torch
    from threadpoolctl import threadpool_info

    from slam.threads import frame_loop_threads

    before = torch.get_num_threads(), [pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"]
    assert before[1], "NumPy's BLAS thread pool was not found"
    with frame_loop_threads():
        assert torch.get_num_threads() == 1
        assert all(pool["num_threads"] == 1 for pool in threadpool_info() if pool["user_api"] == "blas")
    after = torch.get_num_threads(), [pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"]
    assert after == before


class InlineVerificationMapper(Mapper):
    """The reference for the loop closer: each keyframe's candidates verified on the frame loop, nearest first
    until one is accepted, its loop factor added before that keyframe's graph update."""

    last_loop_keyframe = -(10**9)

    def step(self, frame):
        index = self.frames
        pose, scan = self._track(frame)
        self.health.check(index, frame.stamp, scan, pose)
        if self.selector.is_keyframe(pose):
            keyframe = self._new_keyframe(index, frame, pose)
            candidates = self.detector.add(keyframe.fingerprint, self.travelled)
            closures = []
            if keyframe.id - self.last_loop_keyframe >= self.config.loops.min_loop_interval:
                for candidate in candidates[: self.config.loops.max_verifications]:
                    match = self.keyframes[candidate.match]
                    closure = self.verifier.verify(
                        candidate,
                        self.verifier.prepare(keyframe.submap, keyframe.normals),
                        self.verifier.prepare(match.submap, match.normals),
                        inv(self.graph.pose(match.id)) @ self.graph.pose(keyframe.id),
                        self.travelled - self.keyframe_travel[match.id],
                        max(keyframe.deskew_error_deg, match.deskew_error_deg),
                    )
                    closures.append(closure)
                    if closure.accepted:
                        self.graph.add_loop(closure.query, closure.match, closure.match_T_query)
                        self.last_loop_keyframe = keyframe.id
                        break
            self.loops.extend(closures)
            self.graph.update(loop_added=any(closure.accepted for closure in closures))
        return pose


@pytest.fixture(scope="module")
def revisit(tmp_path_factory):
    """Once around a 70 m x 45 m block and 50 m on (vlp16, a scan every 1.5 m), mapped with verification on
    the frame loop (the default)."""
    folder = tmp_path_factory.mktemp("revisit")
    route = block_route(folder / "block.tum", width=70.0, height=45.0, corner=10.0, laps=1.22)
    log_path = simulate_drive(str(route), "vlp16", 0, folder / "log", seed=0, progress=False, frame_spacing=1.5)
    config = load_config()
    log = open_drive_log(log_path, config.data)
    fingerprinter = load_fingerprinter("locnet")
    return log, config, fingerprinter, MappingPipeline(log, config, fingerprinter).run()


def _loops(result):
    return [(loop.query, loop.match, loop.accepted, loop.reason) for loop in result.loops]


def test_synchronous_verification_reproduces_verification_on_the_frame_loop(revisit):
    log, config, fingerprinter, result = revisit
    assert not config.verification.background and result.loops_accepted >= 2, _loops(result)
    # Each verdict arrives in the step of its own keyframe.
    assert all(loop.extra["verdict_frame"] == result.keyframes[loop.query].frame_index for loop in result.loops)
    reference = InlineVerificationMapper(config, fingerprinter, log_start(log, config))
    for _, frame in iter_frames(log):
        reference.step(frame)
    expected = reference.finish()
    assert _loops(result) == _loops(expected)
    for loop, same in zip(result.loops, expected.loops):
        np.testing.assert_allclose(loop.match_T_query, same.match_T_query, atol=1e-6)
    # KISS-ICP's multi-threaded sums differ in the last bits from run to run: poses agree to micrometres.
    np.testing.assert_allclose(result.poses, expected.poses, atol=1e-6)


def test_background_verification_closes_the_same_true_loops_while_the_frame_loop_goes_on(revisit):
    log, config, fingerprinter, synchronous = revisit
    background = config.model_copy(deep=True)
    background.verification.background = True
    result = MappingPipeline(log, background, fingerprinter).run()

    accepted = lambda r: [(loop.query, loop.match) for loop in r.loops if loop.accepted]  # noqa: E731
    assert accepted(result) == accepted(synchronous)
    gt = inv(log.gt_poses[0]) @ log.gt_poses
    for loop in (loop for loop in result.loops if loop.accepted):
        query, match = (result.keyframes[k].frame_index for k in (loop.query, loop.match))
        error_m, error_rad = pose_error(inv(gt[match]) @ gt[query], loop.match_T_query)
        assert error_m < 0.5 and np.degrees(error_rad) < 2.0, f"false loop {query} -> {match}: {error_m:.2f} m"
    # The frame loop did not wait: verdicts came in frames after their keyframe's.
    assert any(loop.extra["verdict_frame"] > result.keyframes[loop.query].frame_index for loop in result.loops)
    assert abs(result.metrics["ate_m"] - synchronous.metrics["ate_m"]) < 0.05, (result.metrics, synchronous.metrics)
