"""End to end: a short simulated drive around a block, mapped into a prior map with loop closures."""

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from locnet.inference import load_fingerprinter
from slam.cli import app
from slam.config import load_config
from slam.datasets.registry import open_drive_log
from slam.map_io import load_prior_map
from slam.mapping import MappingPipeline
from slam.sim import simulate_drive
from slam.types import inv, pose_error

pytestmark = pytest.mark.slow

MAP_FILES = {
    "manifest.json", "graph.g2o", "keyframes.npz", "fingerprints.npy", "submaps/points.npy", "submaps/offsets.npy",
    "map.ply", "poses_kitti.txt", "poses_tum.txt", "loops.csv", "loops_rejected.csv", "config.yaml",
}  # fmt: skip


def block_route(path: Path, width: float = 36.0, height: float = 24.0, corner: float = 6.0, laps: float = 1.3) -> Path:
    """A TUM trajectory once around a rounded block and some way around again (the revisit)."""
    arc = lambda cx, cy, a0: [(cx + corner * np.cos(a0 + a), cy + corner * np.sin(a0 + a)) for a in np.linspace(0, np.pi / 2, 12)]  # noqa: E731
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
    return simulate_drive(str(route), "vlp16", 0, folder / "log", seed=3, progress=False, frame_spacing=1.5)


@pytest.fixture(scope="module")
def mapped(drive, tmp_path_factory):
    config = load_config()
    log = open_drive_log(drive, config.data)
    out = tmp_path_factory.mktemp("maps") / "block"
    result = MappingPipeline(log, config, load_fingerprinter("fast-histogram"), out=out).run()
    return log, result, out


def test_map_has_every_file_and_closes_the_loop(mapped):
    log, result, out = mapped
    files = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
    assert files == MAP_FILES
    prior = load_prior_map(out)
    assert len(prior) == len(result.keyframes) > 10
    assert prior.fingerprint_method == "fast-histogram" and prior.weights_sha256 is None
    assert len(prior.frame_poses) == len(log) == result.frames
    np.testing.assert_allclose(prior.frame_poses[0], np.eye(4), atol=1e-6)
    assert len(prior.map_cloud) > 1000
    assert result.loops_accepted >= 1 and len(prior.loops) == result.loops_accepted

    # Every accepted loop agrees with the ground truth (the bench's definition of a true loop).
    gt = log.gt_poses
    for loop in prior.loops:
        truth = inv(gt[loop["match_frame"]]) @ gt[loop["query_frame"]]
        query, match = loop["query_keyframe"], loop["match_keyframe"]
        accepted = next(lc for lc in result.loops if (lc.query, lc.match) == (query, match) and lc.accepted)
        translation, rotation = pose_error(truth, accepted.match_T_query)
        assert translation < 0.5 and np.degrees(rotation) < 2.0, loop

    assert result.metrics["ate_m"] < 1.0
    assert result.metrics["ate_m"] <= result.metrics["ate_odometry_m"] + 0.05


def test_cli_writes_a_map_and_refuses_foreign_folders(drive, tmp_path):
    runner = CliRunner()
    out = tmp_path / "cli_map"
    args = ["map", str(drive), "--out", str(out), "--frames", "0:15", "--method", "fast-histogram"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert (out / "manifest.json").is_file() and (out / "config.yaml").is_file()
    assert load_prior_map(out).manifest["created"]["frame_range"] == ":15:"

    again = runner.invoke(app, args)
    assert again.exit_code != 0 and "already exists" in again.output
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    refused = runner.invoke(app, ["map", str(drive), "--out", str(foreign), "--method", "fast-histogram", "--overwrite"])
    assert refused.exit_code != 0 and "not a prior map" in refused.output
    assert (foreign / "notes.txt").read_text() == "keep me"
