"""Mapping benchmark, side by side: simulated scans on the real KITTI trajectories 00, 02, 05, 06, 08 and on the
built-in town, mapped by locnet-slam (``MappingPipeline``), its odometry alone (``harness.odometry_only``),
and the peers KISS-ICP, KISS-SLAM and MapClosures (``slam.benchmarks.peers``) on the same frames, under the
fair protocol of ``slam.benchmarks.harness``: every system reads the frames through locnet-slam's loader
with their per-point times and deskews with its own model, and each pose is compared with the ground truth at
the instant it refers to. Each row states its loader and deskew.

Per system it prints ATE RMSE, KITTI drift, loops accepted, true loops (an accepted loop is false when its
ground-truth relative-pose error exceeds 0.5 m or 2 deg), Hz (frame reading included; wall time, and frames per
second of the process's CPU time, which other jobs on the shared machine do not inflate) and peak RSS, as a
Markdown table (tools/output/bench_mapping.md), then checks the mapping issue's done-criteria against it.

Full-rate logs only: KISS-ICP's deskew spreads the motion since the previous frame over one sweep, which on a
frame-thinned log of a 10 Hz sensor (``--frames ::2``) is two frames of motion. The 5 Hz rows come from a sensor
spinning at 5 Hz (``--sensor hdl64-5hz``: every 2nd pose of the route, each sweep spanning the 0.2 s between
them), so every system's deskew sees the motion it models. The whole sequences are
too long for this 2-core machine (00 alone is 4541 frames), so each KITTI route is a contiguous segment
around a real revisit: a stretch driven again more than 30 s later within 3 m (found from the KITTI poses):

    route    frames      revisit (later frames -> earlier frames), direction
    town     0:1617      the whole 1.6 km route: several blocks re-driven, both directions
    kitti00  2240:3440   3280-3426 -> 2343-2467, same direction, ~90 s later
    kitti05  560:1560    1315-1559 -> 560-808, same direction, ~75 s later
    kitti06  0:1101      832-1099 -> 0-289, same direction (the whole sequence)
    kitti08  700:1500    1414-1500 -> 712-799, opposite direction (LocNet is rotation invariant)
    kitti02  3300:4640   4576-4618 -> 3342-3413, opposite direction, short

``--world heldout`` runs the same routes in the held-out world family, which no training or tuning run sees
(table: tools/output/bench_mapping_heldout.md); ``--whole`` maps each route's whole trajectory (KITTI 00: 4541
frames). Each system that closes loops gets "revisits closed": of the ground truth's revisit stretches
(``harness.revisit_stretches``), those where a true loop ties one of its frames to an earlier one.

Logs are simulated once into tools/output/bench_logs (gitignored); each system's figures are cached per
route in tools/output/bench_logs/bench_mapping_results/ and the table is rewritten after every system, so an
interrupted run resumes where it stopped. ``--rerun SYSTEM`` recomputes one system everywhere (e.g. ours
after a code change). The load average next to each row says how busy the shared machine was.

    .venv/bin/python tools/bench_mapping.py                               # all six, cached results reused
    .venv/bin/python tools/bench_mapping.py --routes town kitti00 --rerun locnet-slam kiss-icp
    .venv/bin/python tools/bench_mapping.py --world heldout --systems locnet-slam kiss-slam
    .venv/bin/python tools/bench_mapping.py --world heldout --sensor hdl64-5hz --systems locnet-slam kiss-slam
    .venv/bin/python tools/bench_mapping.py --world heldout --whole --routes kitti00 --systems locnet-slam
    .venv/bin/python tools/bench_mapping.py --every 4 --systems locnet-slam odometry-only kiss-slam kiss-slam-no-times

``--every N`` keeps every Nth frame of each log, as a log with dropped frames (2.5 Hz from the 10 Hz sensor at 4;
each sweep still spans 0.1 s). KISS-ICP's deskew then spreads the motion since the previous frame, N sweeps of it,
over one sweep, so its peers also run without per-point times (``kiss-icp-no-times``, ``kiss-slam-no-times``: deskew
off), and the criteria compare with KISS-SLAM's better row.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from slam.benchmarks.harness import (
    FAMILIES,
    REVISIT_GAP_SECONDS,
    REVISIT_MIN_LENGTH,
    REVISIT_RADIUS,
    REVISIT_SECONDS,
    TRUE_LOOP_DEG,
    TRUE_LOOP_M,
    closed_stretches,
    count_true_loops,
    log_folder,
    loop_error,
    mapping_loops,
    odometry_only,
    peak_rss,
    read_into_page_cache,
    revisit_stretches,
    simulated_log,
    trajectory_figures,
)
from slam.benchmarks.peers import PEERS, installed_versions
from slam.config import load_config
from slam.datasets.base import SubsetLog
from slam.fingerprints import load_fingerprinter
from slam.mapping import MappingPipeline
from slam.sim.routes import load_route
from slam.sim.sensors import SensorProfile, get_sensor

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
SYSTEMS = ("locnet-slam", "odometry-only", "kiss-icp", "kiss-slam", "map-closures")
# The peers fed no per-point times (so their deskew is off): on a log with dropped frames (``--every``) KISS-ICP's
# deskew spreads the motion since the previous frame, several sweeps of it, over one sweep. Tables list these rows
# only where they were run.
NO_TIMES = {"kiss-icp-no-times": "kiss-icp", "kiss-slam-no-times": "kiss-slam"}
NAMES = {
    "locnet-slam": "locnet-slam (ours)",
    "odometry-only": "locnet-slam odometry alone (slam.odometry: KISS-ICP + deskew to the stamp)",
    "kiss-icp": "KISS-ICP (its pipeline, defaults)",
    "kiss-slam": "KISS-SLAM (its pipeline, defaults)",
    "map-closures": "MapClosures (its pipeline, defaults)",
    "kiss-icp-no-times": "KISS-ICP (its pipeline, defaults), no per-point times",
    "kiss-slam-no-times": "KISS-SLAM (its pipeline, defaults), no per-point times",
}
OWN_INPUT = {"loader": "locnet-slam's loader (.bin as written)", "deskew": "slam.odometry, per-point times"}


def segment(route: str, sensor: SensorProfile, whole: bool = False) -> str:
    """The route's frames for ``sensor``: every pose at 10 Hz, every 2nd at 5 Hz (the route's poses are 10 Hz);
    ``whole``: all of the route's poses, not the segment around its revisit."""
    frames = f"0:{len(load_route(route))}" if whole else SEGMENTS[route]
    return frames + ("" if _step(sensor) == 1 else f":{_step(sensor)}")


def _step(sensor: SensorProfile) -> int:
    return round(sensor.period / 0.1)


def loop_errors(truth, loops) -> list[list[float]]:
    """Each accepted loop's (m, deg) off the ground truth: how far the false ones miss the gate."""
    return [[round(v, 3) for v in loop_error(truth, loop)] for loop in loops]


def stretches_closed(truth, loops, period: float) -> list[int]:
    """[closed, all] revisit stretches of the ground truth (``revisit_stretches``, frames ``period`` s apart):
    closed when a true loop ties one of its frames to an earlier one."""
    closed = closed_stretches(truth, loops, revisit_stretches(truth, period))
    return [sum(closed), len(closed)]


def run_system(system: str, log, config, fingerprinter, period: float) -> dict:
    """One system on the log (frames ``period`` s apart): the figures of one table row (JSON-serialisable)."""
    read_into_page_cache(log.path)
    load, cpu = os.getloadavg()[0], time.process_time()
    truth, row = log.gt_poses, dict(OWN_INPUT)
    if system == "locnet-slam":
        result, rss = peak_rss(MappingPipeline(log, config, fingerprinter).run)
        loops = mapping_loops(result)
        poses, hz = result.poses, result.hz
        row |= {"loops": len(loops), "true": count_true_loops(truth, loops), "loop_errors": loop_errors(truth, loops)}
        row |= {"method": fingerprinter.method, "revisits_closed": stretches_closed(truth, loops, period)}
    elif system == "odometry-only":
        run, rss = peak_rss(odometry_only, log, config)
        poses, hz = run.poses, run.hz
        row |= {"loops": None, "true": None}
    else:
        peer, rss = peak_rss(PEERS[system], log) if system in PEERS else peak_rss(PEERS[NO_TIMES[system]], log, False)
        if isinstance(peer, str):
            return {"error": peer}
        poses, hz, truth = peer.poses, peer.hz, peer.truth
        row = {"loader": peer.loader, "deskew": peer.deskew}
        row |= {"loops": None if peer.loops is None else len(peer.loops), "true": peer.true_loops}
        if peer.loops is not None:
            row |= {
                "loop_errors": loop_errors(truth, peer.loops),
                "revisits_closed": stretches_closed(truth, peer.loops, period),
            }
    cpu_hz = len(log) / (time.process_time() - cpu)
    ate, drift = trajectory_figures(truth, poses)
    return {
        "ate_m": float(ate),
        "drift_percent": None if drift is None else float(drift),
        "hz": hz,
        "cpu_hz": cpu_hz,
        "peak_rss_mib": rss,
        "load": load,
        "when": time.strftime("%Y-%m-%d %H:%M"),
        **row,
    }


def peers_installed() -> str:
    return ", ".join(f"{name} {version}" for name, version in installed_versions().items())


def _cell(value, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


def _rows(rows: dict, routes: list[str]) -> list[dict]:
    return [r for route in routes for r in rows.get(route, {}).get("systems", {}).values()]


def _stretches(revisits) -> str:
    """The ground truth's revisit stretches as first-last frames (segment-relative)."""
    if isinstance(revisits, int):  # rows cached before stretches were recorded: a frame count
        return f"{revisits} frames"
    return ", ".join(f"{a}-{b}" for a, b in revisits) or "none"


def _ordinal(n: int) -> str:
    return f"{n}{'th' if 10 <= n % 100 <= 20 else {1: 'st', 2: 'nd', 3: 'rd'}.get(n % 10, 'th')}"


def markdown(
    rows: dict, routes: list[str], world: str, sensor: SensorProfile, frames: dict[str, str], every: int = 1
) -> str:
    dropped = (
        f" Then only every {_ordinal(every)} frame of that log is kept, as a log with dropped frames: "
        f"{every * sensor.period:g} s between frames, each sweep still spanning {sensor.period:g} s."
        if every > 1
        else ""
    )
    lines = [
        f"# Mapping side by side (simulated scans on real trajectories, {FAMILIES[world]} world family)",
        "",
        f"Simulated HDL-64 scans (`--sensor {sensor.name}`, {1 / sensor.period:g} Hz: every {_step(sensor)} pose(s) "
        f"of the route, each sweep spanning the {sensor.period:g} s between frames) of the {FAMILIES[world]} world "
        f"family (`--world {world}`) on the real KITTI trajectories (segments around a real revisit, see the table "
        "of `tools/bench_mapping.py`) and on the built-in town route. Same frames for every "
        "system, under the fair protocol of `slam.benchmarks.harness`: each reads them through locnet-slam's loader "
        "(the .bin points as written: no KITTI elevation correction) with their per-point times and deskews with its "
        "own model; each pose is compared with the ground truth at the instant it refers to (locnet-slam: the frame "
        f"stamp; the KISS-ICP-based peers: the sweep's last point, {sensor.column_times[-1]:.5f} s later). A loop is "
        "true when it is within "
        "0.5 m and 2 deg of the ground-truth relative pose. Hz includes reading the frames (from memory: the log's "
        "files are read once before each system runs, so that none pays the disk alone); CPU Hz is frames per second "
        "of the process's own CPU time (user + system, all threads), which other jobs on the machine do not inflate; "
        "peak RSS is the process's high-water mark while the system ran (it includes the ~1 GB of libraries loaded "
        "before). Shared 2-core machine: the 1-min load average at the start of each run is shown. A revisit "
        f"stretch: frames within {REVISIT_RADIUS:g} m of where the drive was more than {REVISIT_SECONDS:g} s "
        f"earlier, at least {REVISIT_MIN_LENGTH:g} m long, split where the drive leaves for more than "
        f"{REVISIT_GAP_SECONDS:g} s (ground truth); closed when a true loop ties one of its "
        f"frames to an earlier one.{dropped}",
        "",
        "Commands (each row's is kept with its cached figures): "
        + ", ".join(f"`{c}`" for c in dict.fromkeys(r.get("command", "?") for r in _rows(rows, routes)))
        + f". Peers as installed when the table was written: {peers_installed()}.",
        "",
        "| route | frames | revisit stretches (GT) | system | loader | deskew | ATE RMSE m | KITTI drift % "
        "| loops accepted | true loops | revisits closed | Hz | CPU Hz | peak RSS MiB | load | when |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for route in routes:
        info = rows.get(route)
        if info is None:
            lines.append(f"| {route} | {frames[route]} | | not run yet |" + " |" * 12)
            continue
        for system in SYSTEMS + tuple(s for s in NO_TIMES if s in info["systems"]):
            r = info["systems"].get(system)
            name = NAMES[system] + (
                f", {r.get('method', 'locnet')} fingerprints" if system == "locnet-slam" and r else ""
            )
            head = f"| {route} | {info['frames']} | {_stretches(info['revisits'])} | {name} |"
            if r is None or "error" in r:
                lines.append(f"{head} {'not run yet' if r is None else r['error']} |" + " |" * 11)
            else:
                lines.append(
                    f"{head} {r['loader']} | {r['deskew']} | {r['ate_m']:.3f} | {_cell(r['drift_percent'], '.3f')} | "
                    f"{_cell(r['loops'], 'd')} | {_cell(r['true'], 'd')} | {_closed(r)} | {r['hz']:.1f} | "
                    f"{r['cpu_hz']:.1f} | "
                    f"{r['peak_rss_mib']:.0f} | {r['load']:.1f} | {r['when']}"
                    f"{' (an older simulation of the log)' if _older(r, info.get('log_time')) else ''} |"
                )
    lines += ["", "## Loops outside the gate (m, deg off the ground-truth relative pose)", ""] + false_loops(
        rows, routes
    )
    lines += ["", "## Done-criteria of the mapping issue, checked against the table", ""] + criteria(rows, routes)
    return "\n".join(lines) + "\n"


def _closed(row: dict) -> str:
    closed = row.get("revisits_closed")
    return "-" if closed is None else f"{closed[0]}/{closed[1]}"


def false_loops(rows: dict, routes: list[str]) -> list[str]:
    out = []
    for route in routes:
        for system, r in rows.get(route, {}).get("systems", {}).items():
            missed = [e for e in r.get("loop_errors", []) if e[0] > TRUE_LOOP_M or e[1] > TRUE_LOOP_DEG]
            if missed:
                out.append(f"- {route}, {NAMES[system]}: " + ", ".join(f"{t:.2f} m / {d:.1f} deg" for t, d in missed))
    return out or ["- none among the rows that record loop errors"]


def criteria(rows: dict, routes: list[str]) -> list[str]:
    """One line per route and criterion: met, not met (by how much) or not measured."""
    out = []
    for route in routes:
        systems = rows.get(route, {}).get("systems", {})
        ours, kiss = systems.get("locnet-slam"), systems.get("kiss-icp")
        if not ours or "error" in ours:
            out.append(f"- {route}: not measured yet")
            continue
        checks = []
        # Against KISS-SLAM's better row where it ran both with and without per-point times.
        peers = [systems[s] for s in ("kiss-slam", "kiss-slam-no-times") if s in systems and "error" not in systems[s]]
        if peers:
            peer = min(peers, key=lambda row: row["ate_m"])
            good = ours["ate_m"] <= 0.5 * peer["ate_m"]
            checks.append(
                f"ATE {ours['ate_m']:.3f} m {'<=' if good else '>'} half of KISS-SLAM's {peer['ate_m']:.3f} m "
                f"({peer['deskew']}; {'met' if good else 'NOT met'})"
            )
        false = ours["loops"] - ours["true"]
        checks.append(f"{false} false loops of {ours['loops']} ({'met' if false == 0 else 'NOT met'})")
        if "revisits_closed" in ours:
            closed, stretches = ours["revisits_closed"]
            checks.append(
                f"{closed}/{stretches} revisit stretches closed ({'met' if closed == stretches else 'NOT met'})"
            )
        if kiss and "error" not in kiss:
            ratio, cpu_ratio = ours["hz"] / kiss["hz"], ours["cpu_hz"] / kiss["cpu_hz"]
            checks.append(
                f"Hz {ratio:.2f}x KISS-ICP's wall ({'met' if ratio >= 1.0 else 'NOT met'}; loads {ours['load']:.1f} / "
                f"{kiss['load']:.1f}), {cpu_ratio:.2f}x per CPU second (KISS-ICP in-process, not its command line)"
            )
        out.append(f"- {route}: " + "; ".join(checks))
    return out


def _stale(system: str, row: dict, method: str, log_time: str) -> bool:
    """A cached row measured before the log was (re)simulated (the simulator's worlds change between versions), or a
    locnet-slam row mapped with another fingerprint method (rows from before the method was recorded used LocNet's)."""
    return _older(row, log_time) or (system == "locnet-slam" and row.get("method", "locnet") != method)


def _older(row: dict, log_time: str | None) -> bool:
    """``row`` was measured before the log it describes was simulated (times as "%Y-%m-%d %H:%M")."""
    return log_time is not None and "when" in row and row["when"] < log_time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--routes", nargs="*", default=list(SEGMENTS), choices=list(SEGMENTS))
    parser.add_argument("--systems", nargs="*", default=list(SYSTEMS), choices=SYSTEMS + tuple(NO_TIMES))
    parser.add_argument(
        "--rerun",
        nargs="*",
        default=[],
        choices=SYSTEMS + tuple(NO_TIMES),
        help="recompute these systems' cached figures",
    )
    parser.add_argument(
        "--every",
        type=int,
        default=1,
        help="keep every Nth frame of each log (dropped frames; 4 with the 10 Hz sensor: 2.5 Hz)",
    )
    parser.add_argument("--sensor", default="hdl64", help="hdl64 (10 Hz) or hdl64-5hz (5 Hz); slam.sim.sensors")
    parser.add_argument(
        "--world",
        default="town",
        choices=list(FAMILIES),
        help="world family: town (training, the default) or heldout (evaluation only)",
    )
    parser.add_argument(
        "--method",
        default=None,
        help="fingerprint method of locnet-slam's row (default: the config's, map.fingerprint_method)",
    )
    parser.add_argument(
        "--whole", action="store_true", help="each route's whole trajectory, not the segment around its revisit"
    )
    parser.add_argument(
        "--out", type=Path, help="the Markdown table (default: tools/output/bench_mapping[_WORLD][_SENSOR][_whole].md)"
    )
    args = parser.parse_args()
    if args.every < 1:
        parser.error("--every must be at least 1")
    family = "" if args.world == "town" else f"-{args.world}"  # as the logs' folders (harness.log_folder)
    sensor = get_sensor(args.sensor)
    rate = "" if sensor.name == "hdl64" else f"_{sensor.name.replace('-', '_')}"
    kept = "" if args.every == 1 else f"_every{args.every}"
    args.out = args.out or OUTPUT / (
        f"bench_mapping{family.replace('-', '_')}{rate}{'_whole' if args.whole else ''}{kept}.md"
    )
    frames = {route: segment(route, sensor, args.whole) for route in SEGMENTS}
    command = "tools/bench_mapping.py " + " ".join(sys.argv[1:])

    config = load_config()
    method = args.method or config.map.fingerprint_method
    fingerprinter = load_fingerprinter(method, config.map.weights, config)
    RESULTS.mkdir(parents=True, exist_ok=True)
    cached = {
        route: RESULTS / f"{route}{family}_{args.sensor}_{frames[route].replace(':', '-')}{kept}.json"
        for route in SEGMENTS
    }
    # Every cached route shows in the table, in the documented order.
    rows = {route: json.loads(path.read_text()) for route, path in cached.items() if path.exists()}
    shown = [route for route in SEGMENTS if route in rows or route in args.routes]
    for route in args.routes:
        log = simulated_log(LOGS, route, frames[route], config, sensor=args.sensor, world=args.world)
        label = frames[route]
        if args.every > 1:
            log, label = SubsetLog(log, np.arange(0, len(log), args.every)), f"{label}, every {_ordinal(args.every)}"
        period = sensor.period * args.every
        info = rows.setdefault(route, {"frames": f"{len(log)} ({label})", "systems": {}})
        info["revisits"] = revisit_stretches(log.gt_poses, period=period)
        folder = log_folder(LOGS, route, frames[route], 0, args.sensor, args.world)
        simulated = (folder / "sim.json").stat().st_mtime
        info["log_time"] = time.strftime("%Y-%m-%d %H:%M", time.localtime(simulated))
        for system in args.systems:
            if (
                system in info["systems"]
                and system not in args.rerun
                and not _stale(system, info["systems"][system], method, info["log_time"])
            ):
                continue
            print(f"{route}: {system} ...", flush=True)
            info["systems"][system] = run_system(system, log, config, fingerprinter, period) | {"command": command}
            print(f"{route}: {system}: {info['systems'][system]}", flush=True)
            cached[route].write_text(json.dumps(info, indent=1))
            args.out.write_text(markdown(rows, shown, args.world, sensor, frames, args.every))
    args.out.write_text(markdown(rows, shown, args.world, sensor, frames, args.every))
    print(args.out.read_text())


if __name__ == "__main__":
    main()
