"""Map quality without ground truth: the consistency score and the flags separate a right map from the same map
with one loop corrupted."""

import numpy as np
import pytest
from test_mapping import block_route

from slam.config import load_config
from slam.geometry import first_point_per_voxel
from slam.keyframes import KeyframeSelector
from slam.map_quality import MapQuality, RevisitResidual, assess_map, revisit_pairs
from slam.odometry import deskew_scan
from slam.pose_graph import PoseGraph
from slam.sim.routes import load_route
from slam.sim.simulate import DriveSimulator
from slam.types import LoopClosure, inv, pose_error, se2_to_se3
from slam.verification import LoopVerifier


@pytest.fixture(scope="module")
def block_keyframes(tmp_path_factory):
    """Keyframes once around a 70 m x 45 m block and 50 m on (vlp16, a scan every 2 m), their submaps built as the
    mapper builds them from scans at the true poses: the map is right up to the submaps' own sampling."""
    config = load_config()
    path = block_route(tmp_path_factory.mktemp("route") / "block.tum", width=70.0, height=45.0, corner=10.0, laps=1.22)
    drive = DriveSimulator(load_route(str(path)).poses[::2], "vlp16", 0, seed=0)
    poses = inv(drive.poses[0]) @ drive.poses
    selector, verifier = KeyframeSelector(config.keyframes), LoopVerifier(config.verification)
    keyframe_poses, submaps, normals, frames = [], [], [], []
    for i in range(len(poses) - 1):
        frame = drive.scan(i)
        motion = inv(poses[i]) @ poses[i + 1]  # the true sweep motion: deskewed as the odometry would
        points = deskew_scan(frame.points, frame.times, motion, drive.stamps[i + 1] - drive.stamps[i])
        selector.add_scan(poses[i], first_point_per_voxel(points, config.keyframes.submap_voxel))
        if selector.is_keyframe(poses[i]):
            submaps.append(selector.take_keyframe(poses[i])[0])
            normals.append(verifier.normals(submaps[-1]).astype(np.float16))
            keyframe_poses.append(poses[i])
            frames.append(i)
    return config, np.stack(keyframe_poses), submaps, normals, np.array(frames)


def optimized(config, truth: np.ndarray, loops: list[LoopClosure]) -> np.ndarray:
    """The keyframe poses after the mapper's batch optimization, odometry exact, with these loops."""
    graph = PoseGraph(config.graph)
    for pose in truth:
        graph.add_keyframe(pose)
    for loop in loops:
        graph.add_loop(loop.query, loop.match, loop.match_T_query)
    return graph.optimize()


def loop(query: int, match: int, match_T_query: np.ndarray) -> LoopClosure:
    return LoopClosure(query, match, 0.0, match_T_query, 1.0, 0.0, True, "accepted")


def test_a_corrupted_loop_scores_worse_and_its_stretch_is_flagged(block_keyframes):
    config, truth, submaps, normals, frames = block_keyframes
    pairs, _ = revisit_pairs(truth, config.quality)
    assert len(pairs) >= 10, pairs  # the revisit: the block's first ~50 m driven again
    query, match = pairs[len(pairs) // 2]
    measured = inv(truth[match]) @ truth[query]
    wrong = measured @ se2_to_se3(2.5, 0.0, np.radians(3.0))  # a look-alike place 2.5 m / 3 deg off

    good_poses = optimized(config, truth, [loop(query, match, measured)])
    good = assess_map(good_poses, submaps, normals, [loop(query, match, measured)], frames, config.quality)
    # The only loop of the revisit: the graph obeys it and bends the drive before it.
    bad_loops = [loop(query, match, wrong)]
    bad_poses = optimized(config, truth, bad_loops)
    assert pose_error(bad_poses[query], truth[query])[0] > 1.5
    bad = assess_map(bad_poses, submaps, normals, bad_loops, frames, config.quality)

    assert not good.flagged, good.flagged
    assert good.consistency_m < 0.2, good.summary()
    assert bad.consistency_m > 2 * good.consistency_m, (good.summary(), bad.summary())
    # The stretch around the corrupted loop's query keyframe is flagged, by its revisit residuals.
    assert any(s.first_keyframe <= query <= s.last_keyframe for s in bad.flagged), (query, bad.flagged)
    assert all("revisit" in reason for s in bad.flagged for reason in s.reasons)

    # Beside correct loops of the same revisit the graph cannot honour the wrong one: its residual is the largest,
    # over the limit, and flags its stretch.
    others = [loop(q, m, inv(truth[m]) @ truth[q]) for q, m in (pairs[2], pairs[-3])]
    voted = assess_map(
        optimized(config, truth, others + bad_loops), submaps, normals, others + bad_loops, frames, config.quality
    )
    worst = max(voted.loops, key=lambda r: r.translation_m)
    assert (worst.query, worst.match) == (query, match) and worst.translation_m > config.quality.max_loop_residual
    flagged = [s for s in voted.flagged if s.first_keyframe <= query <= s.last_keyframe]
    assert flagged and any("loop to keyframe" in reason for reason in flagged[0].reasons), voted.flagged
    summary = bad.summary()
    assert summary["revisit_pairs"] == len(bad.revisits) > 0 and summary["flagged_stretches"]


def test_headline_says_when_no_revisit_was_scored():
    assert (
        MapQuality([], [], [], 0.0).headline()
        == "no revisit to score (a drive that never returns), 0 flagged stretches"
    )
    scored = MapQuality([], [RevisitResidual(9, 2, 1.0, 0.1, 0.9), RevisitResidual(12, 3, 1.0, 0.3, 0.8)], [], 0.0)
    assert scored.headline() == "consistency 0.200 m over 2 revisit pairs, 0 flagged stretches"
