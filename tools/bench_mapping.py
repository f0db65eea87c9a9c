"""Mapping benchmark: simulated scans on real KITTI trajectories (and the built-in town).

For each route it simulates a drive log (``slam.sim.simulate_drive``, cached under tools/output/bench_logs),
then in the same run maps it with this pipeline and runs KISS-ICP odometry alone on the same frames, and
prints ATE RMSE, KITTI drift, loops accepted, loop precision (an accepted loop is false when its
ground-truth error exceeds 0.5 m or 2 deg) and Hz as a Markdown table (also tools/output/bench_mapping.md).

KISS-SLAM (optional extra "peers") is run too when importable; otherwise the table says so.

    .venv/bin/python tools/bench_mapping.py                          # default: short subsets, documented below
    .venv/bin/python tools/bench_mapping.py --routes kitti00 --frames 0:4541 --sensor hdl64
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from locnet.inference import load_fingerprinter
from slam.config import load_config
from slam.datasets.base import FrameRange
from slam.datasets.registry import open_drive_log
from slam.mapping import MappingPipeline
from slam.metrics import absolute_trajectory_error, kitti_drift
from slam.odometry import Odometry
from slam.sim import simulate_drive
from slam.types import inv, pose_error

OUTPUT = Path(__file__).resolve().parent / "output"
# Default subsets (route frames A:B:STEP), chosen to fit minutes on 2 cores; a STEP > 1 drives the real
# trajectory at STEP x speed. The town's 0:900 closes its first block; the KITTI subsets cover the whole
# sequence thinned, so that their real revisits (00: start near 4434, 08: opposite direction) are inside.
DEFAULT_ROUTES = {"town": "0:900", "kitti00": "0:1600:2", "kitti05": "0:2761:3", "kitti06": "0:1101:2", "kitti08": "0:4071:4", "kitti02": "0:4661:4"}


def loop_precision(log, result) -> tuple[int, int]:
    """(true, accepted) loops judged against ground truth: true when within 0.5 m and 2 deg."""
    gt = log.gt_poses
    true = 0
    accepted = [lc for lc in result.loops if lc.accepted]
    for lc in accepted:
        q, m = result.keyframes[lc.query].frame_index, result.keyframes[lc.match].frame_index
        translation, rotation = pose_error(inv(gt[m]) @ gt[q], lc.match_T_query)
        true += translation <= 0.5 and np.degrees(rotation) <= 2.0
    return true, len(accepted)


def odometry_only(log, config) -> tuple[np.ndarray, float]:
    odometry = Odometry(config.odometry, config.data)
    started = time.perf_counter()
    poses = np.stack([odometry.register_frame(log[i]) for i in range(len(log))])
    return poses, len(log) / (time.perf_counter() - started)


def kiss_slam(log) -> tuple[np.ndarray, float, int] | str:
    """KISS-SLAM's own pipeline (its defaults, its deskew) on the same frames: poses, Hz, closures; or why not."""
    try:
        from kiss_slam.config.config import load_config as kiss_slam_config
        from kiss_slam.slam import KissSLAM
    except ImportError as exc:
        return f"not run: {exc} (pip install 'locnet-slam[peers]')"
    slam = KissSLAM(kiss_slam_config(None))
    started = time.perf_counter()
    for i in range(len(log)):
        frame = log[i]
        slam.process_scan(frame.points, frame.times if frame.times is not None else np.array([]))
    slam.generate_new_node()  # closes the last local map (as its pipeline does at the end)
    poses = np.stack(slam.poses)[: len(log)]
    return poses, len(log) / (time.perf_counter() - started), len(slam.get_closures())


def trajectory_figures(gt, poses) -> tuple[float, float | None]:
    gt = inv(gt[0]) @ gt
    drift = kitti_drift(gt, poses)
    return absolute_trajectory_error(gt, poses).rmse, None if drift is None else drift.translation_percent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--routes", nargs="*", default=list(DEFAULT_ROUTES))
    parser.add_argument("--frames", default=None, help="one A:B:STEP for every route (default: per-route subsets)")
    parser.add_argument("--sensor", default="hdl64")
    parser.add_argument("--method", default="locnet", help="fingerprint method (locnet needs data/locnet_weights.pt)")
    args = parser.parse_args()

    config = load_config()
    fingerprinter = load_fingerprinter(args.method, config.map.weights, config)
    logs = OUTPUT / "bench_logs"
    rows = ["| route | frames | method | ATE RMSE (m) | KITTI drift (%) | loops accepted | loop precision | Hz |", "|---|---|---|---|---|---|---|---|"]
    for route in args.routes:
        frames = args.frames or DEFAULT_ROUTES.get(route, ":")
        folder = logs / f"{route}_{args.sensor}_{frames.replace(':', '-')}"
        if not folder.exists():
            simulate_drive(route, args.sensor, 0, folder, FrameRange.parse(frames), seed=0, progress=False)
        log = open_drive_log(folder, config.data)

        poses, hz = odometry_only(log, config)
        ate, drift = trajectory_figures(log.gt_poses, poses)
        rows.append(f"| {route} | {len(log)} ({frames}) | KISS-ICP odometry | {ate:.2f} | {drift if drift is None else f'{drift:.2f}'} | - | - | {hz:.1f} |")

        result = MappingPipeline(log, config, fingerprinter).run()
        ate, drift = trajectory_figures(log.gt_poses, result.poses)
        true, accepted = loop_precision(log, result)
        precision = f"{true}/{accepted}" if accepted else "-"
        rows.append(
            f"| {route} | {len(log)} ({frames}) | locnet-slam ({args.method}) | {ate:.2f} | "
            f"{drift if drift is None else f'{drift:.2f}'} | {accepted} | {precision} | {result.hz:.1f} |"
        )
        peer = kiss_slam(log)
        if isinstance(peer, str):
            rows.append(f"| {route} | {len(log)} | KISS-SLAM | {peer} | | | | |")
        else:
            ate, drift = trajectory_figures(log.gt_poses, peer[0])
            rows.append(
                f"| {route} | {len(log)} ({frames}) | KISS-SLAM 0.0.2 (defaults) | {ate:.2f} | "
                f"{drift if drift is None else f'{drift:.2f}'} | {peer[2]} | n/a | {peer[1]:.1f} |"
            )
        print("\n".join(rows[-3:]), flush=True)
    table = "\n".join(rows)
    OUTPUT.mkdir(exist_ok=True)
    (OUTPUT / "bench_mapping.md").write_text(table + "\n")
    print(table)


if __name__ == "__main__":
    main()
