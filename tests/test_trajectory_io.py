"""KITTI / TUM trajectory files: round trips, detection, and clear errors on malformed lines."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from slam.trajectory_io import read_trajectory, write_trajectory
from slam.types import DataError


def _random_poses(n, seed=0):
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    poses[:, :3, 3] = rng.uniform(-500, 500, (n, 3))
    return poses


@pytest.mark.parametrize("fmt", ["kitti", "tum"])
def test_round_trip(tmp_path, fmt):
    poses = _random_poses(20)
    stamps = 1e9 + np.arange(20) * 0.1 if fmt == "tum" else None
    path = write_trajectory(tmp_path / f"t.{fmt}", poses, stamps, format=fmt)
    back, back_stamps = read_trajectory(path)
    np.testing.assert_allclose(back, poses, atol=1e-6)
    if fmt == "tum":
        np.testing.assert_allclose(back_stamps, stamps, atol=1e-6)
    else:
        assert back_stamps is None


def test_tum_quaternion_order_is_xyzw(tmp_path):
    (tmp_path / "t.txt").write_text("# stamp tx ty tz qx qy qz qw\n0.5 1 2 3 0 0 0.7071068 0.7071068\n")
    poses, stamps = read_trajectory(tmp_path / "t.txt")
    np.testing.assert_allclose(poses[0, :3, 3], [1, 2, 3])
    np.testing.assert_allclose(poses[0, :3, :3], Rotation.from_euler("z", 90, degrees=True).as_matrix(), atol=1e-6)
    assert stamps[0] == 0.5


def test_real_kitti_poses_read(shared_file):
    poses, stamps = read_trajectory(shared_file("kitti/poses/00.txt"))
    assert poses.shape == (4541, 4, 4) and stamps is None


@pytest.mark.parametrize(
    "text, message",
    [
        ("1 2 3\n", "12 (KITTI"),
        ("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n", ":2: 11 numbers"),
        ("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 x 0 1 0 0 0 0 1 0\n", ":2: not a line of numbers"),
        ("1 0 0 0 0 1 0 0 0 0 1 nan\n", ":1: NaN"),
        ("2 0 0 0 0 1 0 0 0 0 1 0\n", ":1: the 3x3 part is not a rotation"),
        ("0 1 2 3 0 0 0 0\n", ":1: zero quaternion"),
        ("# only a comment\n", "no poses"),
    ],
)
def test_malformed_files_name_the_line(tmp_path, text, message):
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(DataError, match=message.replace("(", r"\(")) as info:
        read_trajectory(path)
    assert str(path) in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(DataError, match="no such trajectory"):
        read_trajectory(tmp_path / "nope.txt")


@settings(max_examples=25, deadline=None)
@given(st.binary(max_size=300))
def test_garbage_gives_data_error_not_crash(tmp_path_factory, blob):
    path = tmp_path_factory.mktemp("garbage") / "t.txt"
    path.write_bytes(blob)
    try:
        poses, _ = read_trajectory(path)
    except DataError:
        return
    assert poses.ndim == 3 and poses.shape[1:] == (4, 4)
