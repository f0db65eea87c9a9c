"""The paper's evaluation runs on both world families and reports the held-out family next to the training one."""

from __future__ import annotations

import numpy as np
import pytest

from locnet.config import RepresentationConfig
from locnet.evaluate import image_key
from slam.config import PipelineConfig
from slam.paper_evaluation import Drive, Evaluation, drive_descriptors, write_outputs

pytestmark = pytest.mark.slow


def test_evaluation_reports_training_and_held_out_families(tmp_path, shared_file):
    shared_file("kitti/poses/06.txt")  # the drives follow the real KITTI 06 trajectory
    config = PipelineConfig()
    config.eval.sequences = ["06"]
    config.eval.frame_step = 100  # 12 scans per drive: the protocol, not the figures
    config.eval.methods = ["locnet", "fast-histogram"]
    evaluation = Evaluation(config, cache_dir=tmp_path / "cache")
    results = evaluation.run()
    assert list(results) == ["town", "heldout"]
    for family in results.values():
        assert set(family.table2) == {"locnet", "fast-histogram"}
        assert all(0.0 <= v <= 1.0 for row in family.table2.values() for v in row.values())
        assert family.scans == {"Seq 06": 12, "Seq 06 vlp16": 12}  # each sensor of eval.sensors on the sequence
        assert list(family.table2["locnet"]) == ["Seq 06", "Seq 06 vlp16"]
    # The two families are different worlds along the same trajectory: the same scans describe differently.
    town = evaluation.drive("town", "kitti06")
    heldout = evaluation.drive("heldout", "kitti06")
    np.testing.assert_allclose(town["positions"], heldout["positions"])
    assert not np.allclose(town["fast-histogram"], heldout["fast-histogram"])

    # Weights trained on another representation (rows by beam or by elevation) get their own images of the same scans.
    (shipped,) = evaluation.representations  # LocNet's
    other = RepresentationConfig(ring_rows="beam" if shipped.ring_rows == "elevation" else "elevation")
    both = drive_descriptors(Drive("kitti06", "hdl64", 0, 0, 100, "town"), [shipped, other], tmp_path / "cache")
    np.testing.assert_array_equal(both[image_key(shipped)], town[image_key(shipped)])
    assert not np.array_equal(both[image_key(other)], town[image_key(shipped)])
    np.testing.assert_array_equal(both["fast-histogram"], town["fast-histogram"])  # the cache kept, images added

    paths = write_outputs(results, config, tmp_path / "out", {"total": 1.0})
    report = paths["report"].read_text()
    assert "training family" in report and "held-out family" in report
    claims = [line for line in report.splitlines() if line.startswith("| LocNet / Fast Histogram")]
    assert len(claims) == 2 and all(line.count("|") == 4 for line in claims)  # per family, one cell per column
    assert "held-out vs training family" in paths["tables"].read_text()
    rows = paths["csv"].read_text().splitlines()
    assert rows[0].startswith("world,") and {r.split(",")[0] for r in rows[1:]} == {"town", "heldout"}
    assert paths["pr_town"].is_file() and paths["pr_heldout"].is_file()
