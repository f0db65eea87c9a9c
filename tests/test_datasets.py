"""KITTI and folder loaders on small synthetic logs written here: layout, ground truth, bad input."""

import numpy as np
import open3d as o3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from slam.config import DataConfig
from slam.datasets import open_drive_log
from slam.datasets.registry import detect_format
from slam.datasets.scans import BadFrameError, iter_frames
from slam.trajectory_io import write_trajectory
from slam.types import DataError, inv, se3

TR = se3(np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]], dtype=float), [0.1, -0.05, -0.3])  # lidar -> camera


def _scan(n_rings=8, per_ring=200, seed=0):
    """A scan in firing order: ring after ring, azimuth sweeping once per ring."""
    rng = np.random.default_rng(seed)
    out = []
    for e in np.radians(np.linspace(5, -20, n_rings)):
        az = np.linspace(0, 2 * np.pi, per_ring, endpoint=False)
        r = rng.uniform(3, 40, per_ring)
        out.append(
            np.column_stack(
                [r * np.cos(e) * np.cos(az), r * np.cos(e) * np.sin(az), r * np.sin(e), rng.random(per_ring)]
            )
        )
    return np.concatenate(out).astype(np.float32)


def _write_kitti(root, n=4, seq="07", fields=False, poses=True):
    seq_dir = root / "sequences" / seq
    (seq_dir / "velodyne").mkdir(parents=True)
    for i in range(n):
        _scan(seed=i).tofile(seq_dir / "velodyne" / f"{i:06d}.bin")
        if fields:
            (seq_dir / "fields").mkdir(exist_ok=True)
            ring = np.repeat(np.arange(8, dtype=np.uint8), 200)
            np.savez(seq_dir / "fields" / f"{i:06d}.npz", ring=ring, time=np.linspace(0, 0.1, 1600, dtype=np.float32))
    (seq_dir / "times.txt").write_text("".join(f"{0.1 * i:.6f}\n" for i in range(n)))
    (seq_dir / "calib.txt").write_text("Tr: " + " ".join(f"{v:.12e}" for v in TR[:3].ravel()) + "\n")
    lidar = np.tile(np.eye(4), (n, 1, 1))
    lidar[:, 0, 3] = np.arange(n) * 1.5
    if poses:
        write_trajectory(root / "poses" / f"{seq}.txt", TR @ lidar @ inv(TR))  # camera poses, as KITTI ships them
    return seq_dir, lidar


def test_kitti_root_and_sequence_folder(tmp_path):
    seq_dir, lidar = _write_kitti(tmp_path)
    for path in (tmp_path, seq_dir):
        assert detect_format(path) == "kitti"
        log = open_drive_log(path)
        assert len(log) == 4
        np.testing.assert_allclose(log.gt_poses, lidar, atol=1e-6)  # inv(Tr) @ P_cam @ Tr
        frame = log[2]
        assert frame.stamp == pytest.approx(0.2)
        assert frame.points.dtype == np.float64 and frame.points.shape == (1600, 3)
        assert frame.ring.max() == 7 and frame.times is None  # rings recovered from the firing order
        np.testing.assert_allclose(frame.points, _scan(seed=2)[:, :3], atol=1e-6)


def test_kitti_fields_side_format(tmp_path):
    _write_kitti(tmp_path, fields=True)
    frame = open_drive_log(tmp_path)[1]
    assert np.array_equal(frame.ring, np.repeat(np.arange(8), 200))
    assert frame.times[-1] == pytest.approx(0.1)


def test_kitti_sequence_choice(tmp_path):
    _write_kitti(tmp_path, seq="00", poses=False)
    _write_kitti(tmp_path, seq="05", poses=False)
    with pytest.raises(DataError, match="00, 05"):
        open_drive_log(tmp_path)
    assert open_drive_log(tmp_path, sequence="5").path.name == "05"
    with pytest.raises(DataError, match="no sequence '09'"):
        open_drive_log(tmp_path, sequence="09")


def test_kitti_bad_input(tmp_path):
    seq_dir, _ = _write_kitti(tmp_path)
    write_trajectory(tmp_path / "poses" / "07.txt", np.tile(np.eye(4), (3, 1, 1)))
    with pytest.raises(DataError, match=r"07.txt: 3 poses for 4 scans"):
        open_drive_log(tmp_path)
    _write_kitti(tmp_path / "b")
    (tmp_path / "b/sequences/07/times.txt").write_text("0.0\n0.1\n0.1\n0.3\n")
    with pytest.raises(DataError, match=r"times.txt:3: duplicate"):
        open_drive_log(tmp_path / "b")
    (tmp_path / "b/sequences/07/times.txt").write_text("0.0\n0.2\n0.1\n0.3\n")
    with pytest.raises(DataError, match=r"times.txt:3: decreasing"):
        open_drive_log(tmp_path / "b")
    _write_kitti(tmp_path / "c")
    velodyne = tmp_path / "c/sequences/07/velodyne"
    (velodyne / "000001.bin").write_bytes((velodyne / "000001.bin").read_bytes()[:-5])
    log = open_drive_log(tmp_path / "c")
    with pytest.raises(DataError, match=r"000001.bin: .* not a multiple of 16"):
        log[1]


def _folder(tmp_path, scans):
    tmp_path.mkdir(parents=True, exist_ok=True)
    for i, scan in enumerate(scans):
        np.save(tmp_path / f"{i:04d}.npy", scan)
    return tmp_path


def test_bad_frames_error_or_skip(tmp_path):
    good = _scan()[:, :3]
    nan = good.copy()
    nan[:1550] = np.nan
    scans = [good, np.zeros((0, 3)), np.zeros((500, 3)), np.full((300, 3), np.inf), nan, good * 1000]
    folder = _folder(tmp_path, scans)
    log = open_drive_log(folder)
    messages = {
        1: "empty scan",
        2: "at the sensor origin",
        3: "NaN or infinite",
        4: "only 50 of 1600",
        5: "only 0 of 1600",
    }
    for index, message in messages.items():
        with pytest.raises(BadFrameError, match=f"{index:04d}.npy \\(frame {index}\\): .*{message}"):
            log[index]
    assert [i for i, _ in iter_frames(log, "skip")] == [0]
    with pytest.raises(BadFrameError):
        list(iter_frames(log, "error"))
    relaxed = open_drive_log(folder, DataConfig(min_points=10))
    assert len(relaxed[4]) == 50  # NaNs dropped, the rest kept


def test_range_filter(tmp_path):
    scan = _scan()[:, :3].astype(np.float64)
    log = open_drive_log(_folder(tmp_path, [scan]), DataConfig(min_range=5.0, max_range=20.0))
    distance = np.linalg.norm(log[0].points, axis=1)
    assert distance.min() >= 5.0 and distance.max() <= 20.0
    assert len(log[0]) == np.count_nonzero((np.linalg.norm(scan, axis=1) >= 5) & (np.linalg.norm(scan, axis=1) <= 20))


def test_folder_pcd_ply_fields_poses_times(tmp_path):
    scan = _scan()
    ring_bottom_first = np.repeat(np.arange(7, -1, -1, dtype=np.uint16), 200)  # Velodyne numbering
    for i, suffix in enumerate([".pcd", ".ply"]):
        cloud = o3d.t.geometry.PointCloud()
        cloud.point.positions = o3d.core.Tensor(scan[:, :3])
        cloud.point.intensity = o3d.core.Tensor(scan[:, 3:4])
        cloud.point.ring = o3d.core.Tensor(ring_bottom_first[:, None])
        cloud.point.time = o3d.core.Tensor(np.linspace(0, 0.1, len(scan), dtype=np.float32)[:, None])
        assert o3d.t.io.write_point_cloud(str(tmp_path / f"{i}{suffix}"), cloud)
    poses = np.tile(np.eye(4), (2, 1, 1))
    poses[1, 1, 3] = 2.0
    write_trajectory(tmp_path / "poses.tum", poses, [10.0, 10.1], format="tum")
    log = open_drive_log(tmp_path)
    assert log.format == "folder" and len(log) == 2
    for frame in (log[0], log[1]):
        assert np.array_equal(frame.ring, 7 - ring_bottom_first)  # renumbered: ring 0 = top
        np.testing.assert_allclose(frame.intensity, scan[:, 3])
        assert frame.times.max() == pytest.approx(0.1)
    assert log[1].stamp == pytest.approx(10.1)  # stamps from the TUM file
    np.testing.assert_allclose(log.gt_poses, poses, atol=1e-9)
    (tmp_path / "times.txt").write_text("1.0\n")
    with pytest.raises(DataError, match="times.txt: 1 timestamps for 2 scans"):
        open_drive_log(tmp_path)


def test_unknown_paths(tmp_path):
    with pytest.raises(DataError, match="no such file"):
        open_drive_log(tmp_path / "missing")
    (tmp_path / "notes.txt").write_text("hi")
    with pytest.raises(DataError, match="not a drive log"):
        open_drive_log(tmp_path)
    with pytest.raises(DataError, match="unknown format"):
        open_drive_log(tmp_path, format="lidar9000")


finite = st.floats(-80, 80, allow_nan=False, width=32)


@settings(max_examples=20, deadline=None)
@given(
    arrays(np.float32, st.tuples(st.integers(1, 300), st.just(4)), elements=finite), st.sampled_from([".bin", ".npy"])
)
def test_valid_arrays_read_back_identically(tmp_path_factory, scan, suffix):
    folder = tmp_path_factory.mktemp("prop")
    scan.tofile(folder / f"0{suffix}") if suffix == ".bin" else np.save(folder / f"0{suffix}", scan)
    config = DataConfig(min_points=1, min_range=0.0, max_range=1e9)
    frame = open_drive_log(folder, config)[0]
    np.testing.assert_array_equal(frame.points, scan[:, :3].astype(np.float64))
    np.testing.assert_array_equal(frame.intensity, scan[:, 3])
    assert len(frame.ring) == len(scan)


@settings(max_examples=30, deadline=None)
@given(st.binary(max_size=400), st.sampled_from([".bin", ".npy", ".pcd", ".ply"]))
def test_garbage_bytes_give_data_error(tmp_path_factory, blob, suffix):
    folder = tmp_path_factory.mktemp("garbage")
    (folder / f"0{suffix}").write_bytes(blob)
    try:
        frame = open_drive_log(folder)[0]
    except DataError:
        return
    assert len(frame) >= DataConfig().min_points
