"""``locnet-slam info DATA``: what the loaders see in a drive log."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from slam.commands.common import console, run_guarded
from slam.config import DataConfig
from slam.types import DataError

EPILOG = "Examples: locnet-slam info logs/k00s1 | locnet-slam info ../shared/data/kitti --sequence 00 | locnet-slam info drive.bag --topic /points"

SAMPLE_FRAMES = 50


def describe(path: Path, config: DataConfig, format: str | None, sequence: str | None) -> Table:
    from slam.datasets import open_drive_log  # the loaders' libraries (Open3D, SciPy), only when a log is read
    from slam.metrics import trajectory_length

    drive_log = open_drive_log(path, config, format=format, sequence=sequence)
    n = len(drive_log)
    sample = np.unique(np.linspace(0, n - 1, min(n, SAMPLE_FRAMES)).round().astype(int))
    counts, rings, bad = [], set(), []
    stamps = []
    with console.status(f"reading {len(sample)} of {n} frames"):
        for index in sample:
            try:
                frame = drive_log[int(index)]
            except DataError as exc:  # a bad frame (too few points, truncated file): counted, not fatal
                bad.append(str(exc))
                continue
            counts.append(len(frame))
            rings.add(int(frame.ring.max()) + 1)
            stamps.append(frame.stamp)
            has_times = frame.times is not None
    table = Table(title=str(path), show_header=False)
    table.add_row("format", drive_log.format + (f" (topic {drive_log.topic})" if hasattr(drive_log, "topic") else ""))
    table.add_row("frames", str(n))
    if counts:
        table.add_row(
            "points per scan",
            f"min {min(counts)} / median {int(np.median(counts))} / max {max(counts)} ({len(counts)} sampled)",
        )
        table.add_row("rings", ", ".join(map(str, sorted(rings))))
        table.add_row("per-point time", "yes" if has_times else "no")
        table.add_row("time span", f"{stamps[-1] - stamps[0]:.2f} s" if len(stamps) > 1 else "one sampled frame")
    if bad:
        table.add_row("bad frames (sampled)", f"{len(bad)}, e.g. {bad[0]}")
    gt = drive_log.gt_poses
    table.add_row("ground truth", "none" if gt is None else f"{len(gt)} poses, {trajectory_length(gt):.1f} m")
    return table


def command(
    data: Path = typer.Argument(..., help="A KITTI root/sequence, a folder of scans, or a ROS1/ROS2/MCAP bag."),
    format: str | None = typer.Option(None, "--format", help="kitti | folder | rosbag (default: detected)."),
    sequence: str | None = typer.Option(None, "--sequence", help="KITTI sequence XX when the root holds several."),
    topic: str | None = typer.Option(None, "--topic", help="PointCloud2 topic of a bag with several."),
) -> None:
    """Show what the loaders see in a drive log: format, frames, points per scan, rings, time span, ground truth."""
    Console().print(run_guarded(describe, data, DataConfig(topic=topic), format, sequence))
