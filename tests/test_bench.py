"""Smoke tests of tools/bench.py's measuring pieces (the benchmark itself runs minutes: `locnet-slam bench`)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from slam.config import PipelineConfig
from slam.types import se2_to_se3

BENCH = Path(__file__).resolve().parents[1] / "tools" / "bench.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("locnet_bench_test", BENCH)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_index_scaling_exact_backends_agree_with_brute_force(bench):
    rng = np.random.default_rng(1)
    real, queries = rng.normal(size=(80, 20)).astype(np.float32), rng.normal(size=(25, 20)).astype(np.float32)
    section = bench.index_scaling(real, (1000,), queries, k=3)
    rows = {row[1]: row for row in section.rows}
    assert "numpy brute force (baseline)" in rows and "scipy cKDTree" in rows
    assert rows["numpy brute force (baseline)"][6] == "1.00"
    for name, row in rows.items():
        assert float(row[4]) > 0  # a measured latency
        if "IVF" not in name:  # exact searches find brute force's nearest every time
            assert row[7] == "1.000", name


def test_isam2_updates_time_every_keyframe_and_the_loops(bench):
    poses = np.stack([se2_to_se3(2.0 * i, 0.1 * np.sin(i), 0.01 * i) for i in range(45)])
    plain, with_loop = bench.isam2_updates(poses, PipelineConfig().finalize(), loop_every=20)
    assert len(plain) + len(with_loop) == 45 and len(with_loop) == 2  # keyframes 20 and 40
    assert np.all(plain > 0) and np.all(with_loop > 0)


def test_peak_rss_sees_a_temporary_allocation(bench):
    before = bench.rss_mib()
    result, peak = bench.peak_rss(lambda: float(np.ones(80 * 2**20 // 8).sum()))  # 80 MiB, freed on return
    assert result == 80 * 2**20 // 8
    assert peak >= before + 60
    assert bench.rss_mib() < peak


def test_ground_truth_gate_of_peer_loops(bench):
    gt = np.stack([se2_to_se3(0, 0, 0), se2_to_se3(10, 1, 0.3)])
    exact = np.linalg.inv(gt[0]) @ gt[1]
    assert bench.within_gate(gt, 0, 1, exact)
    assert not bench.within_gate(gt, 0, 1, se2_to_se3(0.6, 0, 0) @ exact)
    assert not bench.within_gate(gt, 0, 1, exact @ se2_to_se3(0, 0, np.radians(3)))


def test_report_is_markdown_and_written_whole(bench, tmp_path):
    section = bench.Section("stages", ["stage", "median ms"], note="baseline: KISS-ICP")
    section.add("representation", 1.5)
    out = tmp_path / "bench.md"
    bench.write_report(out, "# bench", [section])
    text = out.read_text()
    assert text.startswith("# bench") and "| stage | median ms |\n|---|---|\n| representation | 1.5 |" in text
    assert [p.name for p in tmp_path.iterdir()] == ["bench.md"]  # no temporary left behind
    assert "load average" in bench.load_average()


def test_cli_bench_help():
    from slam.cli import app

    result = CliRunner().invoke(app, ["bench", "--help"])
    assert result.exit_code == 0 and "--quick" in result.output
