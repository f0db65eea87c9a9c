"""Loop verification on real KITTI HDL-64 scans: a known yaw/offset is recovered, a far pair is rejected."""

import numpy as np
import pytest

from slam.config import KeyframeConfig, VerificationConfig
from slam.datasets.scans import read_bin
from slam.geometry import first_point_per_voxel
from slam.types import LoopCandidate, inv, pose_error, se2_to_se3, transform_points
from slam.verification import LoopVerifier

pytestmark = pytest.mark.shared_data


@pytest.fixture(scope="module")
def submap(shared_file):
    """``submap(index)``: one real scan prepared like a keyframe submap (range-cropped, voxelized)."""

    def prepared(index: int) -> np.ndarray:
        points = read_bin(shared_file(f"kitti/sequences/00/velodyne/{index:06d}.bin"))[:, :3].astype(np.float64)
        config = KeyframeConfig()
        within = np.linalg.norm(points, axis=1) <= config.submap_max_range
        return first_point_per_voxel(points[within], config.submap_voxel)

    return prepared


@pytest.fixture(scope="module")
def verifier() -> LoopVerifier:
    return LoopVerifier(VerificationConfig())


def test_recovers_yaw_and_offset_of_a_rotated_copy(verifier, submap):
    match = submap(0)
    truth = se2_to_se3(1.5, -0.8, np.radians(137.0))  # match_T_query: a revisit driving the other way
    query = transform_points(inv(truth), match)
    odometry = se2_to_se3(0.0, 0.0, np.radians(130.0))  # odometry knows the heading, 7 deg off after 200 m
    closure = verifier.verify(LoopCandidate(7, 0, 0.1), query, match, odometry, travelled=200.0)
    assert closure.accepted, closure.reason
    translation, rotation = pose_error(truth, closure.match_T_query)
    assert translation < 0.05 and np.degrees(rotation) < 0.5
    assert closure.fitness > 0.95 and closure.rmse < 0.05
    assert (closure.query, closure.match) == (7, 0)


@pytest.mark.parametrize("match, query", [(94, 95), (198, 199)])
def test_real_consecutive_scans_match_ground_truth(verifier, submap, shared_file, match, query):
    # (Frames 0-5 are left out: there ICP and the ground truth disagree by ~17 % in scale, start-up quirk.)
    from slam.sim.routes import load_route

    shared_file("kitti/poses/00.txt")
    gt = load_route("kitti00").poses  # LiDAR poses from the real ground truth
    closure = verifier.verify(LoopCandidate(1, 0, 0.1), submap(query), submap(match), np.eye(4), travelled=50.0)
    assert closure.accepted, closure.reason
    translation, rotation = pose_error(inv(gt[match]) @ gt[query], closure.match_T_query)
    assert translation < 0.05 and np.degrees(rotation) < 0.5


def test_rejects_a_far_pair(verifier, submap):
    closure = verifier.verify(LoopCandidate(1, 0, 0.1), submap(198), submap(0), np.eye(4), travelled=200.0)
    assert not closure.accepted
    assert closure.fitness < VerificationConfig().min_fitness, closure.reason


def test_rejects_what_odometry_rules_out(verifier, submap):
    match = submap(0)
    # A perfect geometric match that odometry places 40 m away after only 50 m of travel: a look-alike.
    closure = verifier.verify(LoopCandidate(1, 0, 0.1), match, match, se2_to_se3(40.0, 0, 0), travelled=50.0)
    assert not closure.accepted and "odometry" in closure.reason


def test_rejects_a_look_alike_the_other_way_round(verifier, submap):
    match = submap(0)
    # The same place, but odometry says the drive came back the other way: a perfect match at 180 deg off
    # odometry's heading is a symmetric look-alike (a row of identical facades), however well it fits.
    closure = verifier.verify(LoopCandidate(1, 0, 0.1), match, match, se2_to_se3(0, 0, np.pi), travelled=300.0)
    assert not closure.accepted and "heading" in closure.reason, closure.reason
    assert closure.fitness > 0.95  # every other gate would have passed


def test_rejects_a_submap_bent_by_a_sharp_turn_before_any_icp(verifier, submap):
    match = submap(0)
    limit = VerificationConfig().max_deskew_error_deg
    # A perfect match, but one of the submaps holds a scan deskewed 1 deg beyond the limit off the rotation
    # registration found: rejected before ICP (no fitness), at the limit accepted.
    closure = verifier.verify(LoopCandidate(1, 0, 0.1), match, match, np.eye(4), 50.0, deskew_error_deg=limit + 1)
    assert not closure.accepted and "sharp turn" in closure.reason, closure.reason
    assert closure.fitness == 0.0 and closure.extra["deskew_error_deg"] == limit + 1
    closure = verifier.verify(LoopCandidate(1, 0, 0.1), match, match, np.eye(4), 50.0, deskew_error_deg=limit)
    assert closure.accepted, closure.reason
    off = LoopVerifier(VerificationConfig(max_deskew_error_deg=None))
    assert off.verify(LoopCandidate(1, 0, 0.1), match, match, np.eye(4), 50.0, deskew_error_deg=90.0).accepted
