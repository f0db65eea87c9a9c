"""Report figures and Markdown: real PNGs of plausible size, tables and links that resolve."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from slam.report import (
    DPI,
    f1_max_index,
    markdown_table,
    plot_error_histograms,
    plot_localization_probability,
    plot_pr_curves,
    plot_time_series,
    plot_trajectories,
    write_report,
)
from slam.types import se3

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _check_png(path: Path, min_width: int) -> None:
    assert path.read_bytes()[:8] == PNG_MAGIC
    assert path.stat().st_size > 15_000, "suspiciously small figure: probably empty"
    height, width = imread(path).shape[:2]
    assert width >= min_width and height >= 0.4 * min_width
    assert not list(path.parent.glob(".*.tmp")), "temporary file left behind"


@pytest.fixture
def loop_drive():
    angles = np.linspace(0, 2 * np.pi, 120)
    truth = np.stack([se3(translation=[50 * np.cos(a), 30 * np.sin(a), 0]) for a in angles])
    odometry = truth.copy()
    odometry[:, :2, 3] += np.linspace(0, 4, 120)[:, None]
    loops = [(truth[i, :3, 3], truth[i + 60, :3, 3], i % 2 == 0) for i in range(0, 60, 15)]
    return truth, odometry, loops


def test_every_plot_writes_a_real_png(tmp_path, loop_drive):
    truth, odometry, loops = loop_drive
    rng = np.random.default_rng(1)
    recall = np.linspace(0, 1, 40)
    distances = np.arange(0, 50.0)
    figures = {
        plot_trajectories(
            tmp_path / "a" / "traj.png", {"ground_truth": truth, "odometry": odometry}, loops, truth[::10]
        ): 7.5,
        plot_pr_curves(
            tmp_path / "pr.png", {"LocNet": (1 - 0.4 * recall**2, recall), "ESF": (1 - 0.7 * recall, recall)}
        ): 6.4,
        plot_localization_probability(tmp_path / "prob.png", {"LocNet": (distances, 1 - np.exp(-distances / 6))}): 6.4,
        plot_error_histograms(
            tmp_path / "err.png", np.abs(rng.normal(0, 0.05, 300)), np.abs(rng.normal(0, 0.1, 300))
        ): 11.0,
        plot_time_series(
            tmp_path / "ts.png", {"position": (np.arange(50), np.exp(-np.arange(50) / 8))}, "frame", "error (m)"
        ): 8.0,
    }
    for path, width_inches in figures.items():
        _check_png(path, int(0.9 * width_inches * DPI))


def test_positions_work_as_well_as_poses(tmp_path, loop_drive):
    truth, _, _ = loop_drive
    path = plot_trajectories(tmp_path / "xy.png", {"estimate": truth[:, :3, 3]}, keyframes=truth[::5, :3, 3])
    _check_png(path, 1000)


def test_error_histogram_survives_outliers_and_empty_input(tmp_path):
    errors = np.r_[np.full(99, 0.05), 40.0, np.nan]
    _check_png(plot_error_histograms(tmp_path / "outliers.png", errors, errors), 1500)
    path = plot_error_histograms(tmp_path / "empty.png", np.array([]), np.array([]))
    assert path.read_bytes()[:8] == PNG_MAGIC


def test_f1_max_picks_the_best_balance():
    precision = np.array([1.0, 0.9, 0.8, 0.3])
    recall = np.array([0.1, 0.6, 0.7, 1.0])
    assert f1_max_index(precision, recall) == 2  # F1: 0.18, 0.72, 0.747, 0.46


def test_markdown_table_columns_and_formatting():
    table = markdown_table([{"metric": "ATE (m)", "value": 0.123456}, {"metric": "a|b", "value": 3, "note": "x"}])
    lines = table.splitlines()
    assert lines[0] == "| metric | value | note |"
    assert lines[1] == "|---|---|---|"
    assert lines[2] == "| ATE (m) | 0.1235 |  |"
    assert lines[3] == "| a\\|b | 3 | x |"
    assert markdown_table([]) == "*(no rows)*"


def test_write_report_links_existing_figures(tmp_path, loop_drive):
    truth, odometry, loops = loop_drive
    folder = tmp_path / "run"
    traj = plot_trajectories(folder / "figures" / "trajectory.png", {"ground_truth": truth}, loops)
    plot_pr_curves(folder / "pr.png", {"LocNet": (np.array([1.0, 0.5]), np.array([0.2, 0.9]))})
    report = write_report(
        folder,
        "Mapping run",
        ["Simulated drive, 120 frames.", [{"metric": "loops accepted", "value": 2}], traj, Path("pr.png")],
    )
    text = report.read_text()
    assert text.startswith("# Mapping run\n")
    assert "| loops accepted | 2 |" in text
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert links == ["figures/trajectory.png", "pr.png"]
    for link in links:
        assert (folder / link).is_file()


def test_bad_report_keeps_the_previous_one(tmp_path):
    good = write_report(tmp_path, "Good", ["all fine"])
    with pytest.raises(FileNotFoundError, match="missing.png"):
        write_report(tmp_path, "Bad", ["text", Path("missing.png")])
    assert good.read_text() == "# Good\n\nall fine\n"
