"""What rerun logging costs per frame, as a ratio to KISS-ICP odometry on the same real KITTI scans.

Logs a mapping-like stream (scan, growing odometry trajectory of the real KITTI 00 poses, pose, particles,
scalars) to a .rrd for ``--frames`` frames, cycling through the ten real HDL-64 scans in shared/data, and
prints milliseconds per frame, the ratio to odometry (measured in the same run) and the file size.

    .venv/bin/python tools/bench_viz.py [--frames 300]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from slam.benchmarks.harness import odometry_only
from slam.config import PipelineConfig, VizConfig
from slam.datasets import open_drive_log
from slam.trajectory_io import read_kitti_poses
from slam.types import transform_points
from slam.viz import make_visualizer

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "kitti"


def odometry_ms_per_frame(frames, config: PipelineConfig) -> float:
    return float(np.mean(odometry_only(frames[:6], config).frame_ms))  # frames 0-5 are consecutive: real registration


def viz_run(frames, trajectory: np.ndarray, count: int, viz_config: VizConfig, path: Path) -> float:
    rng = np.random.default_rng(0)
    # Scans go to the world frame outside the timed loop: that is the caller's work, not logging's.
    scans = [(transform_points(trajectory[i], frame.points), frame.ring) for i, frame in enumerate(frames)]
    start = time.perf_counter()
    with make_visualizer(f"save:{path}", config=viz_config) as viz:
        for i in range(count):
            pose = trajectory[i]
            viz.set_frame(i, 0.1 * i)
            viz.log_scan(*scans[i % len(scans)])
            viz.log_trajectory("odometry", trajectory[: i + 1])
            viz.log_pose("estimate", pose)
            viz.log_particles(
                np.column_stack([pose[:2, 3] + rng.normal(0, 5, (2000, 2)), rng.uniform(-3, 3, 2000)]), rng.random(2000)
            )
            viz.log_scalar("particle_spread", 5.0)
            viz.log_scalar("error/position", 0.1)
    return 1000 * (time.perf_counter() - start) / count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    args = parser.parse_args()
    if not DATA.is_dir():
        raise SystemExit(f"shared KITTI data not found at {DATA}")
    config = PipelineConfig().finalize()
    log = open_drive_log(DATA, config.data, sequence="00")
    frames = [log[i] for i in range(len(log))]
    trajectory = read_kitti_poses(DATA / "poses" / "00.txt")[: args.frames]
    odometry_ms = odometry_ms_per_frame(frames, config)
    print(f"KISS-ICP odometry (baseline): {odometry_ms:.1f} ms/frame on {len(frames[0])}-point HDL-64 scans")
    with tempfile.TemporaryDirectory() as folder:
        viz_run(frames, trajectory, 20, VizConfig(), Path(folder) / "warmup.rrd")  # imports, first-call setup
        for label, viz_config in (("default (scan_every=5)", VizConfig()), ("every scan", VizConfig(scan_every=1))):
            path = Path(folder) / "bench.rrd"
            ms = viz_run(frames, trajectory, len(trajectory), viz_config, path)
            size = path.stat().st_size
            print(
                f"rerun logging, {label}: {ms:.1f} ms/frame = {ms / odometry_ms:.2f} x odometry; "
                f".rrd {size / 1e6:.1f} MB for {len(trajectory)} frames ({size / len(trajectory) / 1e3:.0f} kB/frame)"
            )


if __name__ == "__main__":
    main()
