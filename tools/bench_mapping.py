"""Mapping benchmark, side by side: simulated scans on the real KITTI trajectories 00, 02, 05, 06, 08 and on the
built-in town, mapped by this pipeline, KISS-ICP odometry alone, KISS-SLAM and MapClosures on the same frames.

Per system it prints ATE RMSE, KITTI drift, loops accepted, true loops (an accepted loop is false when its
ground-truth relative-pose error exceeds 0.5 m or 2 deg), Hz (frame reading included; wall time, and frames per
second of the process's CPU time, which other jobs on the shared machine do not inflate) and peak RSS, as a
Markdown table (tools/output/bench_mapping.md), then checks the mapping issue's done-criteria against it.

Full-rate logs only (every pose, 10 Hz): KISS-SLAM and MapClosures deskew with their own constant-velocity
model, which on a frame-thinned log (``--frames ::2``) spreads two frames of motion over one sweep; that, not
their loop closing, is why they ended 150+ m off on the thinned town. The whole sequences are too long for
this 2-core machine (00 alone is 4541 frames), so each KITTI route is a contiguous segment around a real
revisit: a stretch driven again more than 30 s later within 3 m (found from the KITTI poses):

    route    frames      revisit (later frames -> earlier frames), direction
    town     0:1617      the whole 1.6 km route: several blocks re-driven, both directions
    kitti00  2240:3440   3280-3426 -> 2343-2467, same direction, ~90 s later
    kitti05  560:1560    1315-1559 -> 560-808, same direction, ~75 s later
    kitti06  0:1101      832-1099 -> 0-289, same direction (the whole sequence)
    kitti08  700:1500    1414-1500 -> 712-799, opposite direction (LocNet is rotation invariant)
    kitti02  3300:4640   4576-4618 -> 3342-3413, opposite direction, short

Logs are simulated once into tools/output/bench_logs (gitignored); each system's figures are cached per
route in tools/output/bench_logs/bench_mapping_results/ and the table is rewritten after every system, so an
interrupted run resumes where it stopped. ``--rerun SYSTEM`` recomputes one system everywhere (e.g. ours
after a code change). The load average next to each row says how busy the shared machine was.

    .venv/bin/python tools/bench_mapping.py                               # all six, cached results reused
    .venv/bin/python tools/bench_mapping.py --routes town kitti00 --rerun locnet-slam kiss-icp
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling peers.py
from peers import kiss_slam_peer, map_closures_peer, peak_rss, read_into_page_cache  # noqa: E402

from slam.config import load_config  # noqa: E402
from slam.datasets.base import FrameRange  # noqa: E402
from slam.datasets.registry import open_drive_log  # noqa: E402
from slam.fingerprints import load_fingerprinter  # noqa: E402
from slam.mapping import MappingPipeline  # noqa: E402
from slam.metrics import absolute_trajectory_error, kitti_drift  # noqa: E402
from slam.odometry import Odometry  # noqa: E402
from slam.sim import simulate_drive  # noqa: E402
from slam.threads import frame_loop_threads  # noqa: E402
from slam.types import inv, pose_error  # noqa: E402

OUTPUT = Path(__file__).resolve().parent / "output"
LOGS = OUTPUT / "bench_logs"
RESULTS = LOGS / "bench_mapping_results"
SEGMENTS = {
    "town": "0:1617",
    "kitti00": "2240:3440",
    "kitti06": "0:1101",
    "kitti05": "560:1560",
    "kitti08": "700:1500",
    "kitti02": "3300:4640",
}
SYSTEMS = ("locnet-slam", "kiss-icp", "kiss-slam", "map-closures")
NAMES = {
    "locnet-slam": "locnet-slam (ours)",
    "kiss-icp": "KISS-ICP 1.3 odometry",
    "kiss-slam": "KISS-SLAM (defaults)",
    "map-closures": "MapClosures (defaults)",
}
REVISIT_RADIUS, REVISIT_SECONDS = 3.0, 30.0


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
    """KISS-ICP odometry alone, under the same thread limits as the mapping pipeline."""
    odometry = Odometry(config.odometry, config.data)
    started = time.perf_counter()
    with frame_loop_threads():
        poses = np.stack([odometry.register_frame(log[i]) for i in range(len(log))])
    return poses, len(log) / (time.perf_counter() - started)


def trajectory_figures(gt, poses) -> tuple[float, float | None]:
    gt = inv(gt[0]) @ gt
    drift = kitti_drift(gt, poses)
    return absolute_trajectory_error(gt, poses).rmse, None if drift is None else drift.translation_percent


def revisit_frames(gt: np.ndarray, period: float = 0.1) -> int:
    """Frames that pass within REVISIT_RADIUS of a frame more than REVISIT_SECONDS earlier (ground truth)."""
    pairs = cKDTree(gt[:, :3, 3]).query_pairs(REVISIT_RADIUS, output_type="ndarray")
    later = pairs[np.abs(pairs[:, 1] - pairs[:, 0]) * period > REVISIT_SECONDS].max(axis=1)
    return len(np.unique(later))


def run_system(system: str, log, config, fingerprinter) -> dict:
    """One system on the log: the figures of one table row (JSON-serialisable)."""
    read_into_page_cache(log.path)
    load, cpu = os.getloadavg()[0], time.process_time()
    if system == "locnet-slam":
        result, rss = peak_rss(MappingPipeline(log, config, fingerprinter).run)
        true, accepted = loop_precision(log, result)
        poses, hz, loops = result.poses, result.hz, {"loops": accepted, "true": int(true)}
    elif system == "kiss-icp":
        (poses, hz), rss = peak_rss(odometry_only, log, config)
        loops = {"loops": None, "true": None}
    else:
        peer, rss = peak_rss(kiss_slam_peer if system == "kiss-slam" else map_closures_peer, log)
        if isinstance(peer, str):
            return {"error": peer}
        poses, hz, loops = peer["poses"], peer["hz"], {"loops": peer["loops"], "true": peer["true"]}
    cpu_hz = len(log) / (time.process_time() - cpu)
    ate, drift = trajectory_figures(log.gt_poses, poses)
    drift = None if drift is None else float(drift)
    return {
        "ate_m": float(ate),
        "drift_percent": drift,
        "hz": hz,
        "cpu_hz": cpu_hz,
        "peak_rss_mib": rss,
        "load": load,
        "when": time.strftime("%Y-%m-%d %H:%M"),
        **loops,
    }


def _cell(value, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


def markdown(rows: dict, routes: list[str], command: str) -> str:
    lines = [
        "# Mapping side by side (simulated scans on real trajectories)",
        "",
        "Simulated HDL-64 scans on the real KITTI trajectories (segments around a real revisit, see the table of "
        "`tools/bench_mapping.py`) and on the built-in town, all at the full 10 Hz rate (every pose: the peers' own "
        "deskew needs it). Same frames for every system. A loop is true when it is within 0.5 m and 2 deg of the "
        "ground-truth relative pose. Hz includes reading the frames (from memory: the log's files are read once before "
        "each system runs, so that none pays the disk alone); CPU Hz is frames per second of the process's own "
        "CPU time (user + system, all threads), which other jobs on the machine do not inflate; peak RSS is the process's high-water mark "
        "while the system ran (it includes the ~1 GB of libraries loaded before). Shared 2-core machine: the 1-min "
        "load average at the start of each run is shown.",
        "",
        f"Command: `{command}`",
        "",
        "| route | frames | revisit frames (GT) | system | ATE RMSE m | KITTI drift % | loops accepted | true loops | Hz | CPU Hz | peak RSS MiB | load | when |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for route in routes:
        info = rows.get(route)
        if info is None:
            lines.append(f"| {route} | {SEGMENTS[route]} | | not run yet | | | | | | | | | |")
            continue
        for system in SYSTEMS:
            r = info["systems"].get(system)
            if r is None:
                lines.append(
                    f"| {route} | {info['frames']} | {info['revisits']} | {NAMES[system]} | not run yet | | | | | | | | |"
                )
            elif "error" in r:
                lines.append(
                    f"| {route} | {info['frames']} | {info['revisits']} | {NAMES[system]} | {r['error']} | | | | | | | | |"
                )
            else:
                lines.append(
                    f"| {route} | {info['frames']} | {info['revisits']} | {NAMES[system]} | {r['ate_m']:.2f} | "
                    f"{_cell(r['drift_percent'], '.2f')} | {_cell(r['loops'], 'd')} | {_cell(r['true'], 'd')} | {r['hz']:.1f} | {r['cpu_hz']:.1f} | "
                    f"{r['peak_rss_mib']:.0f} | {r['load']:.1f} | {r['when']} |"
                )
    lines += ["", "## Done-criteria of the mapping issue, checked against the table", ""] + criteria(rows, routes)
    return "\n".join(lines) + "\n"


def criteria(rows: dict, routes: list[str]) -> list[str]:
    """One line per route and criterion: met, not met (by how much) or not measured."""
    out = []
    for route in routes:
        systems = rows.get(route, {}).get("systems", {})
        ours, kiss, peer = systems.get("locnet-slam"), systems.get("kiss-icp"), systems.get("kiss-slam")
        if not ours or "error" in ours:
            out.append(f"- {route}: not measured yet")
            continue
        checks = []
        if kiss and "error" not in kiss:
            better = round(ours["ate_m"], 2) < round(kiss["ate_m"], 2)  # as printed: equal odometry is not "below"
            checks.append(
                f"ATE {ours['ate_m']:.2f} m {'<' if better else '>='} KISS-ICP's {kiss['ate_m']:.2f} m ({'met' if better else 'NOT met'})"
            )
        if peer and "error" not in peer:
            good = round(ours["ate_m"], 2) <= round(peer["ate_m"], 2)
            checks.append(f"{'<=' if good else '>'} KISS-SLAM's {peer['ate_m']:.2f} m ({'met' if good else 'NOT met'})")
        false = ours["loops"] - ours["true"]
        checks.append(f"{false} false loops of {ours['loops']} ({'met' if false == 0 else 'NOT met'})")
        short = 10.0 - ours["hz"]
        checks.append(
            f"{ours['hz']:.1f} Hz wall at load {ours['load']:.1f} ({'met' if short <= 0 else f'NOT met, {short:.1f} Hz short'}), "
            f"{ours['cpu_hz']:.1f} Hz of CPU time"
        )
        out.append(f"- {route}: " + "; ".join(checks))
    return out


def route_log(route: str, sensor: str, config):
    frames = SEGMENTS[route]
    folder = LOGS / f"{route}_{sensor}_{frames.replace(':', '-')}"
    if not folder.exists():
        print(f"simulating {route} {frames} ({sensor}) into {folder} ...", flush=True)
        simulate_drive(route, sensor, 0, folder, FrameRange.parse(frames), seed=0, progress=False)
    return open_drive_log(folder, config.data)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--routes", nargs="*", default=list(SEGMENTS), choices=list(SEGMENTS))
    parser.add_argument("--systems", nargs="*", default=list(SYSTEMS), choices=SYSTEMS)
    parser.add_argument(
        "--rerun", nargs="*", default=[], choices=SYSTEMS, help="recompute these systems' cached figures"
    )
    parser.add_argument("--sensor", default="hdl64")
    parser.add_argument("--method", default="locnet", help="fingerprint method")
    parser.add_argument("--out", type=Path, default=OUTPUT / "bench_mapping.md")
    args = parser.parse_args()
    command = "tools/bench_mapping.py " + " ".join(sys.argv[1:])

    config = load_config()
    fingerprinter = load_fingerprinter(args.method, config.map.weights, config)
    RESULTS.mkdir(parents=True, exist_ok=True)
    rows = {}
    for route in SEGMENTS:  # every cached route shows in the table, in the documented order
        cached = RESULTS / f"{route}_{args.sensor}_{SEGMENTS[route].replace(':', '-')}.json"
        if cached.exists():
            rows[route] = json.loads(cached.read_text())
    shown = [route for route in SEGMENTS if route in rows or route in args.routes]
    for route in args.routes:
        log = route_log(route, args.sensor, config)
        cached = RESULTS / f"{route}_{args.sensor}_{SEGMENTS[route].replace(':', '-')}.json"
        info = rows.setdefault(route, {"frames": f"{len(log)} ({SEGMENTS[route]})", "systems": {}})
        info["revisits"] = revisit_frames(log.gt_poses)
        for system in args.systems:
            if system in info["systems"] and system not in args.rerun:
                continue
            print(f"{route}: {system} ...", flush=True)
            info["systems"][system] = run_system(system, log, config, fingerprinter)
            print(f"{route}: {system}: {info['systems'][system]}", flush=True)
            cached.write_text(json.dumps(info, indent=1))
            args.out.write_text(markdown(rows, shown, command))
    args.out.write_text(markdown(rows, shown, command))
    print(args.out.read_text())


if __name__ == "__main__":
    main()
