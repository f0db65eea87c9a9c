"""Memory of a long mapping run: RSS along the run must not grow with the raw scans kept in memory.

Simulates a long session (default: the whole of KITTI 00's trajectory, every 2nd pose, 2271 HDL-64 frames, in
a child process so that the simulator's meshes stay out of this process's memory; cached in
tools/output/bench_logs) unless --log is given, maps it with the real pipeline (LocNet fingerprints,
verification, iSAM2) and prints the resident set size at every 10 % of the run, the peak, the growth per frame
over the second half (a least-squares slope) and what holding every raw scan would cost for comparison.

    .venv/bin/python tools/bench_memory.py                                 # ~15-30 min on 2 cores
    .venv/bin/python tools/bench_memory.py --sensor vlp16 --frames 0:1000  # shorter
    .venv/bin/python tools/bench_memory.py --log logs/k00s0                # an existing drive log
    .venv/bin/python tools/bench_memory.py --map-out tools/output/bench_logs/map_kitti00_hdl64_s0_--2
                                                                           # the map tools/bench_reloc.py reuses
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from slam.benchmarks.harness import peak_rss_mib, rss_mib, simulated_log
from slam.config import load_config
from slam.datasets.registry import open_drive_log
from slam.fingerprints import load_fingerprinter
from slam.mapping import MappingPipeline

LOGS = Path(__file__).resolve().parent / "output" / "bench_logs"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--log", type=Path, help="an existing drive log (default: simulate one)")
    parser.add_argument("--route", default="kitti00")
    parser.add_argument("--sensor", default="hdl64")
    parser.add_argument("--frames", default="::2")
    parser.add_argument("--method", default="locnet")
    parser.add_argument("--map-out", type=Path, help="keep the prior map here (e.g. for tools/bench_reloc.py)")
    args = parser.parse_args()

    config = load_config()
    workdir = Path(tempfile.mkdtemp(prefix="bench_memory-"))
    if args.log is None:
        started = time.perf_counter()
        log = simulated_log(LOGS, args.route, args.frames, config, sensor=args.sensor, isolate=True)
        print(f"{args.route} {args.frames} with {args.sensor}: {log.path} ({time.perf_counter() - started:.0f} s)")
    else:
        log = open_drive_log(args.log, config.data)
    n = len(log)
    scan_mib = np.mean([len(log[i]) for i in np.linspace(0, n - 1, 10).astype(int)]) * 3 * 8 / 2**20  # float64 xyz
    marks = {int(round(n * p / 50)) - 1: 2 * p for p in range(1, 51)}  # RSS every 2 %, printed every 10 %
    samples: list[tuple[float, int, float, float]] = []
    baseline = rss_mib()
    started = time.perf_counter()

    def on_frame(index: int) -> None:
        if index in marks:
            samples.append((marks[index], index + 1, rss_mib(), time.perf_counter() - started))
            if marks[index] % 10 == 0:
                print(f"  {marks[index]:5.0f} %  frame {index + 1:5d}  RSS {samples[-1][2]:7.0f} MiB  {samples[-1][3]:6.0f} s  "
                      f"load {os.getloadavg()[0]:.1f}", flush=True)  # fmt: skip

    print(f"mapping {n} frames of {log.path} ({args.method}); RSS before: {baseline:.0f} MiB", flush=True)
    result = MappingPipeline(
        log, config, load_fingerprinter(args.method), out=args.map_out or workdir / "map", on_frame=on_frame
    ).run()
    after = rss_mib()

    second_half = [s for s in samples if s[0] > 50]
    # A least-squares slope, so that one allocator step at a sample does not decide the figure.
    growth_per_frame = float(np.polyfit([s[1] for s in second_half], [s[2] for s in second_half], 1)[0])
    print()
    print(f"frames {n}, keyframes {len(result.keyframes)}, loops accepted {result.loops_accepted}, {result.hz:.1f} Hz")
    for percent in (25, 50, 75, 100):
        nearest = min(samples, key=lambda s: abs(s[0] - percent))
        print(f"RSS at {percent:3d} % (frame {nearest[1]:5d}): {nearest[2]:7.0f} MiB")
    print(f"RSS after saving the map: {after:.0f} MiB; peak RSS of the process: {peak_rss_mib():.0f} MiB")
    print(f"growth over the second half (least squares): {1024 * growth_per_frame:.1f} KiB/frame; "
          f"one raw scan is {1024 * scan_mib:.0f} KiB, so keeping every scan would add {scan_mib * n:.0f} MiB")  # fmt: skip
    print(f"ratio growth / raw scan: {growth_per_frame / scan_mib:.3f} (1.0 = every raw scan kept)")
    # What a map must keep: one voxelized submap per keyframe (verification and the map cloud need them).
    submaps_mib = sum(keyframe.submap.nbytes for keyframe in result.keyframes) / 2**20
    print(f"keyframe submaps held: {submaps_mib:.0f} MiB, {1024 * submaps_mib / len(result.keyframes):.0f} KiB per "
          f"keyframe = {1024 * submaps_mib / n:.1f} KiB per frame")  # fmt: skip
    if result.warnings:
        print(f"{len(result.warnings)} odometry warnings, e.g. {result.warnings[0]}")
    print(f"load average at the end: {os.getloadavg()[0]:.1f}; (work folder {workdir})")


if __name__ == "__main__":
    main()
