"""What the peers' figures depend on: the loader, the per-point times, and the instant their poses are compared at.

On one simulated route (default: KITTI 06, all 1101 frames at 10 Hz) it runs KISS-ICP and KISS-SLAM four ways
each: their own command lines with the ``kitti`` loader (KISS-ICP's 0.205 deg elevation correction for real
KITTI applied to exact simulated scans) and with the generic loader on the same ``velodyne/`` folder (neither
gives per-point times for ``.bin`` scans, so no deskew), and in-process through ``slam.benchmarks.peers`` on
the frames locnet-slam reads, without and with the per-point times. Each result is compared with the ground
truth at the frame stamps and at each sweep's last point (the instant KISS-ICP's deskew expresses its pose
at); locnet-slam's own odometry (``slam.benchmarks.harness.odometry_only``, poses at the stamp) is the
reference row. This is the evidence for the fair protocol in ``slam.benchmarks.harness``, which
``tools/bench_mapping.py`` follows.

Each run is cached in tools/output/bench_logs/peer_inputs/ (rerun with --rerun); the table goes to
tools/output/bench_peer_inputs.md.

    .venv/bin/python tools/bench_peer_inputs.py                     # kitti06 0:1101
    .venv/bin/python tools/bench_peer_inputs.py --route town --frames 0:1617
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from slam.benchmarks import peers
from slam.benchmarks.harness import (
    ground_truth_at,
    load_average,
    odometry_only,
    read_into_page_cache,
    simulated_log,
    trajectory_figures,
)
from slam.config import load_config

OUTPUT = Path(__file__).resolve().parent / "output"
LOGS = OUTPUT / "bench_logs"
# (key, system, how it is fed): "cli-kitti" / "cli-generic" run the peer's command line with that loader.
RUNS = [
    ("locnet-slam-odometry", "locnet-slam odometry", "in-process, with times"),
    ("kiss-icp-cli-kitti", "kiss-icp", "cli-kitti"),
    ("kiss-icp-cli-generic", "kiss-icp", "cli-generic"),
    ("kiss-icp-no-times", "kiss-icp", "in-process, no times"),
    ("kiss-icp-times", "kiss-icp", "in-process, with times"),
    ("kiss-slam-cli-kitti", "kiss-slam", "cli-kitti"),
    ("kiss-slam-cli-generic", "kiss-slam", "cli-generic"),
    ("kiss-slam-no-times", "kiss-slam", "in-process, no times"),
    ("kiss-slam-times", "kiss-slam", "in-process, with times"),
]


def measure(key: str, system: str, how: str, log, config, workdir: Path) -> dict:
    read_into_page_cache(log.path)
    load = os.getloadavg()[0]
    sweep_end = float(log[0].times.max())  # the same for every frame of a simulated sensor, to 1e-5 s
    if system == "locnet-slam odometry":
        run = odometry_only(log, config)
        poses, seconds, loader, deskew, extra = (
            run.poses,
            run.seconds,
            "locnet-slam's loader",
            "slam.odometry, per-point times",
            {},
        )
    else:
        if how.startswith("cli-"):
            shutil.rmtree(workdir, ignore_errors=True)
            result = peers.command_line(system, log, how.removeprefix("cli-"), workdir)
        else:
            result = peers.PEERS[system](log, times=how.endswith("with times"))
        if isinstance(result, str):
            return {"error": result}
        poses, seconds, loader, deskew = result.poses, result.seconds, result.loader, result.deskew
        extra = {"loops": None if result.loops is None else len(result.loops), "true": result.true_loops}
    offsets = np.full(len(log), sweep_end)
    stamps = np.array([log.stamps[i] for i in range(len(log))])  # the loader's (times.txt)
    at_stamp = trajectory_figures(log.gt_poses, poses)
    at_end = trajectory_figures(ground_truth_at(log.gt_poses, stamps, offsets), poses)
    return {
        "system": system,
        "fed": how,
        "loader": loader,
        "deskew": deskew,
        "ate_stamp_m": at_stamp[0],
        "drift_stamp_percent": at_stamp[1],
        "ate_sweep_end_m": at_end[0],
        "drift_sweep_end_percent": at_end[1],
        "seconds": seconds,
        "load": load,
        "when": time.strftime("%Y-%m-%d %H:%M"),
        **extra,
    }


def _cell(value, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


def markdown(rows: dict, route: str, frames: str, n: int, command: str) -> str:
    lines = [
        f"# Peer inputs on simulated {route} {frames} ({n} frames, 10 Hz)",
        "",
        "ATE RMSE (after SE(3) alignment) and KITTI drift against the ground truth at the frame stamps and at each "
        "sweep's last point (stamp + 0.09995 s). `cli-kitti` / `cli-generic`: the peer's own command line with its "
        "`kitti` loader (0.205 deg elevation correction) or its generic loader on the `velodyne/` folder (no "
        "per-point times for .bin: no deskew); seconds of the whole command. In-process: "
        "`slam.benchmarks.peers` on the frames locnet-slam reads; seconds of the frame loop.",
        "",
        f"Command: `{command}`",
        "",
        "| system | fed | deskew | ATE m at stamp | drift % at stamp | ATE m at sweep end | drift % at sweep end | loops (true) | seconds | load | when |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, _, _ in RUNS:
        r = rows.get(key)
        if r is None:
            lines.append(f"| {key} | not run yet | | | | | | | | | |")
        elif "error" in r:
            lines.append(f"| {key} | {r['error']} | | | | | | | | | |")
        else:
            loops = "-" if r.get("loops") is None else f"{r['loops']} ({_cell(r.get('true'), 'd')})"
            lines.append(
                f"| {r['system']} | {r['fed']} | {r['deskew']} | {r['ate_stamp_m']:.3f} | "
                f"{_cell(r['drift_stamp_percent'], '.3f')} | {r['ate_sweep_end_m']:.3f} | "
                f"{_cell(r['drift_sweep_end_percent'], '.3f')} | {loops} | {r['seconds']:.0f} | {r['load']:.1f} | {r['when']} |"
            )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--route", default="kitti06")
    parser.add_argument("--frames", default="0:1101")
    parser.add_argument("--runs", nargs="*", default=[key for key, _, _ in RUNS], choices=[key for key, _, _ in RUNS])
    parser.add_argument("--rerun", action="store_true", help="recompute cached runs")
    parser.add_argument("--out", type=Path, default=OUTPUT / "bench_peer_inputs.md")
    args = parser.parse_args()
    command = "tools/bench_peer_inputs.py " + " ".join(sys.argv[1:])
    config = load_config()
    log = simulated_log(LOGS, args.route, args.frames, config)
    cache = LOGS / "peer_inputs" / f"{args.route}_{args.frames.replace(':', '-')}"
    cache.mkdir(parents=True, exist_ok=True)
    rows = {p.stem: json.loads(p.read_text()) for p in cache.glob("*.json")}
    for key, system, how in RUNS:
        if key not in args.runs or (key in rows and not args.rerun):
            continue
        print(f"{key} ... ({load_average()})", flush=True)
        rows[key] = measure(key, system, how, log, config, cache / "work" / key)
        (cache / f"{key}.json").write_text(json.dumps(rows[key], indent=1))
        print(f"{key}: {rows[key]}", flush=True)
        args.out.write_text(markdown(rows, args.route, args.frames, len(log), command))
    args.out.write_text(markdown(rows, args.route, args.frames, len(log), command))
    print(args.out.read_text())


if __name__ == "__main__":
    main()
