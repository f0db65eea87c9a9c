"""Keyframe selection and submaps."""

import numpy as np
import pytest

from slam.config import load_config
from slam.keyframes import KeyframeSelector
from slam.types import se2_to_se3


def test_the_first_keyframes_submaps_take_the_scans_after_them():
    config = load_config().keyframes
    assert config.submap_frames == 5
    selector = KeyframeSelector(config)
    submaps, completed = {}, []
    for i in range(8):  # 1 m per frame along x; each scan sees one marker at its own place, (i, 5 + 0.5 i) in the world
        pose = se2_to_se3(float(i), 0.0, 0.0)
        deskew_error = 4.0 if i == 2 else 0.1 * i  # scan 2: a sharp turn's onset
        points = np.array([[10.0 - i, -2.0, 0.0], [10.0 - i, 2.0, 0.0], [0.0, 5.0 + 0.5 * i, 0.0]])
        selector.add_scan(pose, points, deskew_error)
        completed.append(selector.completed)
        if i in (0, 3, 7):  # a keyframe with one scan before it, one with four, one with the last five
            submaps[i] = selector.take_keyframe(pose)
    markers = {i: submap[submap[:, 1] > 4.0] for i, (submap, _) in submaps.items()}
    assert len(markers[0]) == 1 and len(markers[3]) == 4  # the scans there were so far
    # Each submap carries the largest deskew error of its scans: scan 2's in those that hold it.
    assert [submaps[i][1] for i in (0, 3, 7)] == pytest.approx([0.0, 4.0, 0.7])
    assert [len(c) for c in completed] == [0, 0, 0, 0, 2, 0, 0, 0]  # completed once five scans were in
    for (number, submap, deskew_error), origin in zip(completed[4], (0.0, 3.0)):
        assert number == (0 if origin == 0.0 else 1) and deskew_error == 4.0
        found = submap[submap[:, 1] > 4.0]
        found = found[np.argsort(found[:, 1])]
        # The first five scans' markers, each where it was seen, in the keyframe's own frame.
        assert np.allclose(found[:, :2], np.c_[np.arange(5.0) - origin, 5.0 + 0.5 * np.arange(5.0)], atol=1e-5)
