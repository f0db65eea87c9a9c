"""Simulator benchmark: throughput, simulated HDL-64 vs real KITTI scans, and KISS-ICP drift on a simulated stretch.

    .venv/bin/python tools/bench_sim.py [--scans 60] [--odometry-frames 500]

Prints scans/s per sensor (scan generation in memory, tiles cached after the first scan, and the full
simulate_drive including world building and writing), a side-by-side table of simulated kitti00 HDL-64
scans vs the ten real KITTI 00 scans in ../shared/data, and the KITTI drift of slam.odometry on simulated
kitti00 frames.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from locnet.representation import ring_histograms
from slam.benchmarks.harness import odometry_only
from slam.config import load_config
from slam.datasets import open_drive_log
from slam.datasets.base import FrameRange
from slam.datasets.rings import recover_rings
from slam.metrics import kitti_drift
from slam.sim import DriveSimulator, load_route, simulate_drive

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "kitti" / "sequences" / "00" / "velodyne"
console = Console()


def throughput(route, sensor: str, scans: int) -> tuple[float, float]:
    simulator = DriveSimulator(route.poses, sensor, 0, seed=0, stamps=route.stamps)
    started = time.perf_counter()
    simulator.scan(0)  # builds the tiles in range
    first = time.perf_counter() - started
    started = time.perf_counter()
    for i in range(1, scans + 1):
        simulator.scan(i)
    return scans / (time.perf_counter() - started), first


def scan_stats(points: np.ndarray, ring: np.ndarray) -> dict:
    rings = np.unique(ring)
    per_ring = np.bincount(ring.astype(int))[rings]
    ranges = np.linalg.norm(points, axis=1)
    image = ring_histograms(points, ring)
    return {
        "points": len(points),
        "rings": len(rings),
        "per_ring": np.median(per_ring),
        "range": np.percentile(ranges, [5, 25, 50, 75, 95]),
        "ground": float(np.mean(points[:, 2] < -1.4)),
        "image": image,
    }


def compare(sim_frames: list, real_paths: list[Path]) -> None:
    sim = [scan_stats(f.points, f.ring) for f in sim_frames]
    real = []
    for path in real_paths:
        points = np.fromfile(path, dtype=np.float32).reshape(-1, 4)[:, :3].astype(np.float64)
        ring, _ = recover_rings(points, expected_rings=64)
        real.append(scan_stats(points, ring))
    table = Table(title=f"simulated kitti00 HDL-64 ({len(sim)} scans) vs real KITTI 00 ({len(real)} scans), means")
    for column in ("quantity", "simulated", "real"):
        table.add_column(column)
    mean = lambda stats, key: np.mean([s[key] for s in stats], axis=0)  # noqa: E731
    table.add_row("points / scan", f"{mean(sim, 'points'):.0f}", f"{mean(real, 'points'):.0f}")
    table.add_row("rings", f"{mean(sim, 'rings'):.1f}", f"{mean(real, 'rings'):.1f}")
    table.add_row("median points / ring", f"{mean(sim, 'per_ring'):.0f}", f"{mean(real, 'per_ring'):.0f}")
    for label, k in zip(("range p5", "range p25", "range p50", "range p75", "range p95"), range(5)):
        table.add_row(f"{label} (m)", f"{mean(sim, 'range')[k]:.1f}", f"{mean(real, 'range')[k]:.1f}")
    table.add_row("ground share (z < -1.4 m)", f"{mean(sim, 'ground'):.3f}", f"{mean(real, 'ground'):.3f}")
    sim_image, real_image = mean(sim, "image"), mean(real, "image")
    # LocNet input: per-ring histograms of consecutive-point 2D distances in [1, 41) cm (rows sum to <= 1)
    l1_rows = np.abs(sim_image - real_image).sum(axis=1)
    real_spread = np.mean([np.abs(s["image"] - real_image).sum(axis=1).mean() for s in real])
    table.add_row(
        "share of distances in [1, 41) cm", f"{sim_image.sum(1).mean():.3f}", f"{real_image.sum(1).mean():.3f}"
    )
    table.add_row("mean-histogram L1, per ring (sim vs real)", f"{l1_rows.mean():.3f}", "")
    table.add_row("  rings 0-31 / 32-63", f"{l1_rows[:32].mean():.3f} / {l1_rows[32:].mean():.3f}", "")
    table.add_row("real scans' own L1 to the real mean", "", f"{real_spread:.3f}")
    console.print(table)
    worst = np.argsort(l1_rows)[-3:][::-1]
    centres = 1.0 + 0.5 * np.arange(80) + 0.25
    for r in worst:
        console.print(
            f"  ring {r}: L1 {l1_rows[r]:.3f}; histogram mean distance sim {np.average(centres, weights=sim_image[r] + 1e-12):.1f} cm "
            f"vs real {np.average(centres, weights=real_image[r] + 1e-12):.1f} cm; in-range share sim {sim_image[r].sum():.2f} vs real {real_image[r].sum():.2f}"
        )


def odometry_drift(frames: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "k00"
        started = time.perf_counter()
        simulate_drive("kitti00", "hdl64", 0, out, FrameRange(0, frames), seed=0, progress=False)
        simulated = time.perf_counter() - started
        config = load_config()
        log = open_drive_log(out, config.data)
        odometry = odometry_only(log, config)
        drift = kitti_drift(log.gt_poses, odometry.poses)
    console.print(
        f"simulate_drive kitti00 hdl64 {frames} frames: {frames / simulated:.1f} scans/s (world building + writing included)\n"
        f"KISS-ICP (slam.odometry, deskew on) on it: {odometry.hz:.1f} frames/s; KITTI drift "
        + (
            "n/a (< 100 m)"
            if drift is None
            else f"{drift.translation_percent:.2f} % translation, {drift.rotation_deg_per_m:.4f} deg/m"
        )
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scans", type=int, default=60, help="scans timed per sensor")
    parser.add_argument(
        "--odometry-frames", type=int, default=500, help="simulated kitti00 frames for the drift check (0: skip)"
    )
    args = parser.parse_args()

    route = load_route("kitti00")
    for sensor in ("hdl64", "vlp16", "os1-128"):
        rate, first = throughput(route, sensor, args.scans)
        console.print(
            f"{sensor:8s} {rate:6.1f} scans/s in memory ({args.scans} scans; first scan incl. world tiles {first:.1f} s)"
        )

    if REAL.is_dir():
        simulator = DriveSimulator(route.poses, "hdl64", 0, seed=0, stamps=route.stamps)
        # spread over the route's first kilometre like the real scans (0-5, 94/95, 198/199)
        compare([simulator.scan(i) for i in (0, 2, 4, 94, 95, 198, 199, 400, 600, 800)], sorted(REAL.glob("*.bin")))
    else:
        console.print(f"[yellow]real KITTI scans not found at {REAL}; skipping the sim-vs-real table")
    if args.odometry_frames:
        odometry_drift(args.odometry_frames)
    return 0


if __name__ == "__main__":
    sys.exit(main())
