"""Known-answer tests for the code behind the headline figures: pair selection, PR curves and F1max,
localization probability, loop candidates and the ground truth in a map's frame. Every expected value is
worked out by hand in the comments."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from locnet.evaluate import localization_probability
from locnet.metrics import candidate_pairs, pair_curve, precision_recall
from slam.config import LoopConfig
from slam.loop_closure import LoopDetector
from slam.relocalization import ground_truth_in_map_frame
from slam.sim.truth import best_fit_alignment, map_consistent_ground_truth
from slam.types import se2_to_se3


def test_candidate_pairs_drop_only_close_in_time_pairs_of_the_same_drive():
    stamps = np.array([0.0, 1.0, 2.0, 10.0, 1.5])
    logs = np.array([0, 0, 0, 0, 1])
    i, j = candidate_pairs(stamps, logs, exclude_window_s=5.0)
    # Same drive: only pairs >= 5 s apart, i.e. (0,3), (1,3), (2,3); scan 4 is another drive: paired with all.
    assert sorted(zip(i.tolist(), j.tolist())) == [(0, 3), (0, 4), (1, 3), (1, 4), (2, 3), (2, 4), (3, 4)]


def test_precision_recall_and_f1max_by_hand():
    # Sorted by distance: 0.1 (match), 0.2 (no), 0.2 (match), 0.5 (no); the tied 0.2s are one threshold.
    curve = precision_recall(np.array([0.2, 0.1, 0.5, 0.2]), np.array([False, True, False, True]))
    np.testing.assert_allclose(curve.thresholds, [0.1, 0.2, 0.5])
    np.testing.assert_allclose(curve.precision, [1.0, 2 / 3, 0.5])  # TP / predicted = 1/1, 2/3, 2/4
    np.testing.assert_allclose(curve.recall, [0.5, 1.0, 1.0])  # TP / 2 positives
    # F1 = 2PR / (P + R): 2/3, 0.8, 2/3.
    np.testing.assert_allclose(curve.f1, [2 / 3, 0.8, 2 / 3])
    assert curve.f1max == pytest.approx(0.8)
    assert curve.best_threshold == pytest.approx(0.2)
    assert curve.positives == 2


def test_pair_curve_counts_a_pair_as_true_within_p_metres():
    positions = np.array([[0.0, 0, 0], [2.9, 0, 0], [3.1, 0, 0], [50.0, 0, 0]])
    i, j = np.array([0, 0, 0]), np.array([1, 2, 3])
    # Pair (0,1) is 2.9 m apart (true at p = 3), (0,2) 3.1 m (false), (0,3) 50 m (false).
    curve = pair_curve(np.array([0.3, 0.1, 0.2]), positions, i, j, p=3.0)
    assert curve.positives == 1
    # Ascending distances 0.1 (false), 0.2 (false), 0.3 (true): precision 0, 0, 1/3; recall 0, 0, 1.
    np.testing.assert_allclose(curve.precision, [0.0, 0.0, 1 / 3])
    assert curve.f1max == pytest.approx(0.5)  # 2 * (1/3) * 1 / (4/3)


def test_localization_probability_by_hand():
    # Queries drive along x every 2 m; only query 2 matches the map keyframe at its own place (4, 0).
    query = np.array([[0.0, 0.0], [2.0, 0.0], [4.0, 0.0], [6.0, 0.0]])
    map_positions = np.array([[4.0, 0.0], [100.0, 0.0]])
    descriptor_d = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 0.0]])  # nearest: m1, m1, m0, m1
    x, probability, share = localization_probability(descriptor_d, map_positions, query, p=3.0)
    assert share == pytest.approx(0.25)
    # A start at query k needs the travel to query 2: 4 m, 2 m, 0 m; query 3 never localizes.
    at = {float(d): float(pr) for d, pr in zip(x, probability)}
    assert at[0.0] == pytest.approx(0.25)
    assert at[1.5] == pytest.approx(0.25)
    assert at[2.0] == pytest.approx(0.5)
    assert at[4.0] == pytest.approx(0.75)
    assert at[50.0] == pytest.approx(0.75)


def test_loop_detector_proposes_only_keyframes_far_enough_behind():
    detector = LoopDetector(LoopConfig(exclude_recent_distance=10.0, top_k=2, max_fingerprint_distance=1.0))
    fingerprints = np.eye(5, dtype=np.float32) * 10  # far apart from each other
    for k, travelled in enumerate([0.0, 5.0, 10.0, 15.0]):
        assert detector.add(fingerprints[k], travelled) == []  # eligible ones are ~14 away in fingerprint space
    # At 20 m the keyframes at 0, 5, 10 m are eligible (>= 10 m behind); 15 m is not.
    query = fingerprints[1] + np.array([0, 0.3, 0, 0, 0], dtype=np.float32)  # 0.3 from keyframe 1
    candidates = detector.add(query, 20.0)
    assert [(c.query, c.match) for c in candidates] == [(4, 1)]  # the second nearest is ~14 away: over 1.0
    assert candidates[0].fingerprint_distance == pytest.approx(0.3, abs=1e-6)
    # The same fingerprint as the last keyframe (15 m, now 5 m behind) is never proposed.
    assert [c.match for c in detector.add(fingerprints[3], 20.0)] == []


def test_map_consistent_ground_truth_takes_the_nearest_keyframes_offset():
    truth = np.stack([se2_to_se3(x, 0.0, 0.0) for x in (0.0, 10.0)])  # true keyframe poses
    offsets = [se2_to_se3(0.5, 0.0, 0.0), se2_to_se3(0.0, -1.0, 0.1)]  # the map's local error at each
    keyframe_poses = np.stack([offsets[k] @ truth[k] for k in range(2)])
    gt = np.stack([se2_to_se3(1.0, 0.0, 0.0), se2_to_se3(9.0, 0.0, 0.0)])
    expected = np.stack([offsets[0] @ gt[0], offsets[1] @ gt[1]])
    np.testing.assert_allclose(map_consistent_ground_truth(gt, keyframe_poses, truth), expected, atol=1e-12)


def test_ground_truth_in_map_frame_by_hand(tmp_path):
    # The map was built from a log whose origin sits at (100, 0) in the world; the query log's at (110, 5),
    # turned 90 deg. A query pose at its own origin is then at (10, 5) in the map, heading +90 deg.
    map_log, query_log = tmp_path / "map_log", tmp_path / "query_log"
    for folder, origin in ((map_log, se2_to_se3(100.0, 0.0, 0.0)), (query_log, se2_to_se3(110.0, 5.0, np.pi / 2))):
        folder.mkdir()
        (folder / "sim.json").write_text(json.dumps({"world_T_origin": origin.tolist()}))
    manifest = {"created": {"input_path": str(map_log)}}
    log = SimpleNamespace(path=query_log, gt_poses=np.stack([np.eye(4), se2_to_se3(1.0, 0.0, 0.0)]))
    in_map = ground_truth_in_map_frame(log, manifest)
    np.testing.assert_allclose(in_map[0], se2_to_se3(10.0, 5.0, np.pi / 2), atol=1e-12)
    np.testing.assert_allclose(in_map[1][:3, 3], [10.0, 6.0, 0.0], atol=1e-12)  # 1 m forward = +y in the map
    # No simulator info for the query log: unknown, not guessed.
    assert ground_truth_in_map_frame(SimpleNamespace(path=tmp_path, gt_poses=log.gt_poses), manifest) is None


def test_the_truth_in_the_map_frame_uses_the_best_fit_alignment_of_the_maps_ate(tmp_path, monkeypatch):
    # The mapping drive went 4 m straight on from its origin; the map drew all of it turned 2 deg and shifted
    # (0.3, -0.2) m: a rigid offset, which the best fit undoes exactly, whereas the first-frame anchoring alone
    # would leave 0.36 m at every frame.
    (tmp_path / "sim.json").write_text(json.dumps({"world_T_origin": se2_to_se3(100.0, 0.0, 0.0).tolist()}))
    truth = np.stack([se2_to_se3(x, 0.0, 0.0) for x in range(5)])
    drawn = se2_to_se3(0.3, -0.2, np.radians(2.0))
    prior = SimpleNamespace(manifest={"created": {"input_path": str(tmp_path)}}, frame_poses=drawn @ truth)
    import slam.datasets

    monkeypatch.setattr(slam.datasets, "open_drive_log", lambda path: SimpleNamespace(gt_poses=truth))
    np.testing.assert_allclose(best_fit_alignment(prior, None), drawn, atol=1e-9)
    # A map whose per-frame poses do not match its log (another frame range): unknown.
    prior.frame_poses = prior.frame_poses[:3]
    assert best_fit_alignment(prior, None) is None
