"""Prior map folder: round trip, atomic replacement, and the refusals load_prior_map promises."""

import json

import numpy as np
import pytest

import slam.map_io as map_io
from locnet.index import FingerprintIndex, Rerank
from slam.config import PipelineConfig
from slam.map_io import MAP_FORMAT_VERSION, MapError, load_prior_map, save_prior_map
from slam.pose_graph import PoseGraph, load_g2o
from slam.types import Keyframe, LoopClosure, se2_to_se3, transform_points

EXPECTED_FILES = {
    "manifest.json", "graph.g2o", "keyframes.npz", "fingerprints.npy", "submaps/points.npy", "submaps/offsets.npy",
    "submaps/normals.npy", "map.ply", "poses_kitti.txt", "poses_tum.txt", "loops.csv", "loops_rejected.csv", "config.yaml",
    "sessions/0/poses_kitti.txt", "sessions/0/poses_tum.txt",
}  # fmt: skip


def make_map_inputs(seed: int = 0, keyframes: int = 6, frames_per_keyframe: int = 3):
    rng = np.random.default_rng(seed)
    config = PipelineConfig().finalize()
    graph = PoseGraph(config.graph)
    kfs = []
    for i in range(keyframes):
        pose = se2_to_se3(2.0 * i, 0.1 * i, 0.05 * i)
        graph.add_keyframe(pose)
        submap = rng.uniform(-10, 10, size=(200 + 10 * i, 3))
        normals = rng.normal(size=submap.shape)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        kfs.append(
            Keyframe(
                i,
                i * frames_per_keyframe,
                0.1 * i * frames_per_keyframe,
                pose,
                rng.normal(size=8),
                submap,
                normals,
                deskew_error_deg=0.5 * i,
            )
        )
    graph.add_loop(keyframes - 1, 0, se2_to_se3(10.0, 0.5, 0.25))
    graph.optimize()
    for kf in kfs:
        kf.pose = graph.pose(kf.id)
    n = keyframes * frames_per_keyframe
    frame_poses = np.stack([se2_to_se3(2.0 * i / frames_per_keyframe, 0, 0) for i in range(n)])
    loops = [
        LoopClosure(keyframes - 1, 0, 0.12, se2_to_se3(10.0, 0.5, 0.25), 0.81, 0.07, True, "accepted"),
        LoopClosure(3, 1, 0.4, np.eye(4), 0.2, 0.5, False, "fitness 0.20 < 0.50"),
    ]
    return dict(
        keyframes=kfs,
        graph=graph,
        frame_poses=frame_poses,
        frame_stamps=0.1 * np.arange(n),
        loops=loops,
        config=config,
        fingerprint_method="test-random",
        weights_sha256="ab" * 32,
        creation={"input_path": "/logs/x", "frame_range": "::"},
    )


def test_round_trip_writes_every_file(tmp_path):
    inputs = make_map_inputs()
    path = save_prior_map(tmp_path / "map", **inputs)
    files = {p.relative_to(path).as_posix() for p in path.rglob("*") if p.is_file()}
    assert files == EXPECTED_FILES
    assert not [p for p in tmp_path.iterdir() if p.name != "map"], "temporary folders left behind"

    prior = load_prior_map(path, expected_weights_sha256="ab" * 32)
    kfs = inputs["keyframes"]
    assert len(prior) == len(kfs)
    np.testing.assert_allclose(prior.keyframe_poses, np.stack([kf.pose for kf in kfs]))
    np.testing.assert_array_equal(prior.keyframe_frames, [kf.frame_index for kf in kfs])
    np.testing.assert_allclose(prior.fingerprints, np.stack([kf.fingerprint for kf in kfs]), rtol=1e-6)
    # read from disk as queries need them: an index over the map's fingerprints holds no copy of what it re-ranks
    assert isinstance(prior.fingerprints, np.memmap)
    rerank = Rerank(index_dims=2, shortlist=3, distance=lambda q, c: np.linalg.norm(c - q, axis=1))
    index = FingerprintIndex(prior.fingerprints, rerank=rerank)
    assert np.shares_memory(index.fingerprints, prior.fingerprints)
    assert index.query(prior.fingerprints[4], k=1)[1] == 4
    for i, kf in enumerate(kfs):
        np.testing.assert_allclose(prior.submap(i), kf.submap, atol=1e-5)  # stored as float32
        np.testing.assert_allclose(prior.submap_normals(i), kf.normals, atol=2e-3)  # float16
        assert prior.keyframe(i).deskew_error_deg == kf.deskew_error_deg  # loop verification's turn gate needs it
    assert prior.map_cloud.shape[1] == 3 and 0 < len(prior.map_cloud) <= sum(len(kf.submap) for kf in kfs)
    assert [(lp["query_frame"], lp["match_frame"]) for lp in prior.loops] == [(15, 0)]
    assert prior.loops[0]["fitness"] == pytest.approx(0.81)
    np.testing.assert_allclose(
        prior.frame_poses, inputs["frame_poses"], atol=1e-6
    )  # KITTI text keeps 9 significant digits
    tum = np.loadtxt(path / "poses_tum.txt")
    assert tum.shape == (len(inputs["frame_poses"]), 8)
    manifest = prior.manifest
    assert manifest["format_version"] == MAP_FORMAT_VERSION and manifest["units"] == "m"
    assert manifest["frames"] == "world_T_lidar" and manifest["created"]["input_path"] == "/logs/x"
    assert manifest["fingerprint"] == {"method": "test-random", "dim": 8, "weights_sha256": "ab" * 32}
    assert set(manifest["files"]) == EXPECTED_FILES - {"manifest.json"}
    g2o_poses, _ = load_g2o(path / "graph.g2o")
    np.testing.assert_allclose(g2o_poses, prior.keyframe_poses, atol=1e-4)


def test_failure_mid_write_keeps_previous_map(tmp_path, monkeypatch):
    path = save_prior_map(tmp_path / "map", **make_map_inputs(seed=0))
    before = (path / "manifest.json").read_text()

    def crash(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(map_io, "write_trajectory", crash)
    with pytest.raises(RuntimeError, match="disk full"):
        save_prior_map(path, **make_map_inputs(seed=1), overwrite=True)
    assert (path / "manifest.json").read_text() == before
    load_prior_map(path)  # still whole, checksums intact
    assert [p.name for p in tmp_path.iterdir()] == ["map"], "partial folder left behind"

    monkeypatch.undo()
    save_prior_map(path, **make_map_inputs(seed=1), overwrite=True)
    assert (path / "manifest.json").read_text() != before


def test_refuses_to_overwrite(tmp_path):
    path = save_prior_map(tmp_path / "map", **make_map_inputs())
    with pytest.raises(MapError, match="already exists"):
        save_prior_map(path, **make_map_inputs())
    other = tmp_path / "notes"
    other.mkdir()
    (other / "thesis.tex").write_text("precious")
    with pytest.raises(MapError, match="not a prior map"):
        save_prior_map(other, **make_map_inputs(), overwrite=True)
    assert (other / "thesis.tex").read_text() == "precious"


def test_load_refusals(tmp_path):
    with pytest.raises(MapError, match="folder not found"):
        load_prior_map(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(MapError, match="manifest.json missing"):
        load_prior_map(tmp_path / "empty")

    path = save_prior_map(tmp_path / "map", **make_map_inputs())
    with pytest.raises(MapError, match="weights"):
        load_prior_map(path, expected_weights_sha256="cd" * 32)

    points = path / "submaps" / "points.npy"
    original = points.read_bytes()
    points.write_bytes(original[:-4] + b"\0\0\0\1")
    with pytest.raises(MapError, match=r"points\.npy: checksum mismatch"):
        load_prior_map(path)
    points.write_bytes(original)

    manifest_path = path / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    manifest_path.write_text(json.dumps({**manifest, "format_version": MAP_FORMAT_VERSION + 1}))
    with pytest.raises(MapError, match="format version"):
        load_prior_map(path)
    manifest_path.write_text("{ not json")
    with pytest.raises(MapError, match="corrupt manifest"):
        load_prior_map(path)


def test_a_version_1_map_without_normals_still_loads_and_tracks(tmp_path):
    """Maps written before the submap normals were stored (format version 1) stay usable: they load without
    normals, and relocalization estimates them itself."""
    from slam.relocalization import submap_source
    from slam.relocalization.tracking import MapRegistration

    path = save_prior_map(tmp_path / "map", **make_map_inputs())
    (path / "submaps" / "normals.npy").unlink()
    manifest = json.loads((path / "manifest.json").read_text())
    del manifest["files"]["submaps/normals.npy"]
    (path / "manifest.json").write_text(json.dumps({**manifest, "format_version": 1}))
    prior = load_prior_map(path)
    assert prior.submap_normals(0) is None
    registration = MapRegistration(prior.map_cloud, PipelineConfig().reloc, prior.keyframe_poses, submap_source(prior))
    target = registration.local_map(prior.keyframe_poses[0][:2, 3])
    assert target.has_normals() and np.allclose(np.linalg.norm(np.asarray(target.normals), axis=1), 1.0)


def test_map_cloud_is_voxelized_and_covers_every_submap():
    """Many overlapping submaps merge into one voxel grid: the cloud grows with the mapped extent, not with the
    number of submaps, and every submap's region is in it."""
    from scipy.spatial import cKDTree

    from slam.map_io import build_map_cloud

    rng = np.random.default_rng(0)
    wall = np.column_stack([rng.uniform(0, 10, 20000), np.zeros(20000), rng.uniform(0, 3, 20000)])  # a 10 m x 3 m wall
    poses = np.repeat(np.eye(4)[None], 60, axis=0)
    poses[:, 0, 3] = np.repeat([0.0, 100.0], 30)  # 30 submaps at each of two places
    cloud = build_map_cloud(poses, [wall] * 60, voxel=0.5)
    one_wall = 20 * 6  # 0.5 m voxels over 10 m x 3 m
    assert one_wall <= len(cloud) <= 2 * 2 * one_wall
    assert np.all(cKDTree(cloud).query(transform_points(poses[-1], wall))[0] < 0.5)
    assert np.all(cKDTree(cloud).query(wall)[0] < 0.5)


def test_a_map_without_submap_deskew_errors_loads_them_as_zero(tmp_path):
    """Maps written before keyframes kept their submap's deskew error load with none (0 deg): loop verification's
    turn gate then passes their keyframes, as it did when they were built."""
    path = save_prior_map(tmp_path / "map", **make_map_inputs())
    stored = dict(np.load(path / "keyframes.npz"))
    assert stored["deskew_errors"].tolist() == [0.5 * i for i in range(6)]
    del stored["deskew_errors"]
    np.savez(path / "keyframes.npz", **stored)
    manifest = json.loads((path / "manifest.json").read_text())
    manifest["files"]["keyframes.npz"] = map_io._sha256(path / "keyframes.npz")
    (path / "manifest.json").write_text(json.dumps(manifest))
    prior = load_prior_map(path)
    assert prior.keyframe_deskew_errors.tolist() == [0.0] * 6 and prior.keyframe(3).deskew_error_deg == 0.0
