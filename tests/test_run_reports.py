"""The report.md each map / relocalize / demo run writes: tables and figures that exist."""

import re

import numpy as np

from slam.map_quality import FlaggedStretch, LoopResidual, MapQuality, RevisitResidual
from slam.mapping import MappingResult
from slam.relocalization import RelocResult, summarize
from slam.run_reports import reloc_rows, write_demo_report, write_mapping_report, write_reloc_report
from slam.types import Keyframe, LoopClosure, se2_to_se3


def _circle(n, radius=20.0, noise=0.0):
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([se2_to_se3(radius * np.cos(a) + noise * a, radius * np.sin(a), a + np.pi / 2) for a in angles])


def _mapping_result():
    gt = _circle(40)
    odometry = _circle(40, noise=0.5)
    keyframes = [Keyframe(i, 4 * i, 0.4 * i, gt[4 * i], np.zeros(4), np.zeros((1, 3))) for i in range(10)]
    loops = [
        LoopClosure(9, 0, 0.5, np.eye(4), 0.9, 0.05, True),
        LoopClosure(8, 2, 1.5, np.eye(4), 0.2, 0.40, False, "fitness"),
    ]
    return MappingResult(40, keyframes, loops, odometry, gt, [], 4.0, {"odometry": 3.0},
                         {"ate_m": 0.1, "ate_odometry_m": 1.2}), gt  # fmt: skip


def _reloc_result():
    gt = _circle(30)
    poses = gt.copy()
    poses[:5, 0, 3] += 8.0  # wrong while searching
    statuses = ["searching"] * 5 + ["converged"] + ["tracking"] * 24
    result = RelocResult(None, np.arange(30), statuses, poses, np.arange(30) * 0.1, np.full(30, 1.0), np.full(30, 0.9),
                         np.full(30, 0.7), np.full(5, 1e-3), np.arange(30) * 4.2, gt)  # fmt: skip
    result.summary = summarize(result, 3.0)
    return result


def _links_exist(report):
    text = report.read_text()
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert links and all((report.parent / link).is_file() for link in links)
    return text


def test_mapping_report_has_table_and_trajectory_figure(tmp_path):
    result, gt = _mapping_result()
    text = _links_exist(write_mapping_report(tmp_path, result, gt))
    header = next(line for line in text.splitlines() if "loops accepted" in line)
    values = text.splitlines()[text.splitlines().index(header) + 2]
    assert "ATE odometry (m)" in header and "| 1.2 |" in values and "| 1 |" in values  # one accepted loop


def test_mapping_report_shows_the_map_quality_and_the_flagged_stretches(tmp_path):
    result, gt = _mapping_result()
    result.quality = MapQuality(
        loops=[LoopResidual(9, 0, 1.25, 3.0)],
        revisits=[RevisitResidual(9, 0, 0.5, 0.62, 0.8), RevisitResidual(8, 1, 0.4, 0.1, 0.9)],
        flagged=[FlaggedStretch(8, 9, 32, 36, ("loop to keyframe 0: residual 1.25 m / 3.0 deg",))],
        seconds=0.2,
    )
    text = write_mapping_report(tmp_path, result, gt).read_text()
    assert "## Map quality (no ground truth)" in text and "| 0.36 |" in text  # consistency: mean of 0.62 and 0.1
    assert "- frames 32-36 (keyframes 8-9): loop to keyframe 0: residual 1.25 m / 3.0 deg" in text
    assert "| 36 | 0 | 1.25 | 3 |" in text  # the loop residual row: query frame, match frame, m, deg


def test_reloc_report_and_rows(tmp_path):
    result = _reloc_result()
    text = _links_exist(write_reloc_report(tmp_path, result))
    assert "localized" in text and "tracking_errors" in text
    row = reloc_rows([(7, result)])[0]
    assert row["start (route pose)"] == 7 and row["converged after (m)"] == 21.0 and row["< 0.1 m & 0.2 deg"] == "100 %"


def test_demo_report_combines_stages(tmp_path):
    result, gt = _mapping_result()
    report = write_demo_report(tmp_path, result, [(0, _reloc_result())], gt, "vlp16", 2, {"map": 12.0}, True)
    text = _links_exist(report)
    assert "## Mapping" in text and "## Relocalization" in text and "map.rrd" in text and "12 s" in text
