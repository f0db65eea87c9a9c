"""Memory of a long mapping run: RSS along the run must not grow with the raw scans kept in memory.

Simulates a long VLP-16 session (default: KITTI 00's trajectory, every 2nd pose, 1500 frames) unless --log
is given, maps it with the real pipeline (LocNet fingerprints, verification, iSAM2) and prints the resident
set size at every 10 % of the run, the peak, and what holding every raw scan would cost for comparison.

    .venv/bin/python tools/bench_memory.py                       # ~10 min on 2 cores
    .venv/bin/python tools/bench_memory.py --frames 0:1000:2     # shorter
    .venv/bin/python tools/bench_memory.py --log logs/k00s0      # an existing drive log
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_mb() -> float:
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * PAGE / 1e6


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3  # kilobytes on Linux


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--log", type=Path, help="an existing drive log (default: simulate one)")
    parser.add_argument("--route", default="kitti00")
    parser.add_argument("--sensor", default="vlp16")
    parser.add_argument("--frames", default="0:3000:2")
    parser.add_argument("--method", default="locnet")
    args = parser.parse_args()

    from locnet.inference import load_fingerprinter
    from slam.config import load_config
    from slam.datasets.registry import open_drive_log
    from slam.mapping import MappingPipeline

    workdir = Path(tempfile.mkdtemp(prefix="bench_memory-"))
    log_path = args.log
    if log_path is None:
        log_path = workdir / "log"
        started = time.perf_counter()
        # Simulated in a child process so that the simulator's world meshes stay out of this RSS.
        subprocess.run([sys.executable, "-m", "slam.cli", "simulate", "--route", args.route, "--sensor", args.sensor,
                        "--frames", args.frames, "--out", str(log_path)], check=True, stdout=subprocess.DEVNULL)  # fmt: skip
        print(f"simulated {args.route} {args.frames} with {args.sensor} in {time.perf_counter() - started:.0f} s", flush=True)

    config = load_config()
    log = open_drive_log(log_path, config.data)
    n = len(log)
    scan_mb = np.mean([len(log[i]) for i in np.linspace(0, n - 1, 10).astype(int)]) * 3 * 8 / 1e6  # float64 xyz
    marks = {int(round(n * p / 10)) - 1: 10 * p for p in range(1, 11)}
    samples: list[tuple[float, int, float, float]] = []
    baseline = rss_mb()
    started = time.perf_counter()

    def on_frame(index: int) -> None:
        if index in marks:
            samples.append((marks[index], index + 1, rss_mb(), time.perf_counter() - started))
            print(f"  {marks[index]:5.0f} %  frame {index + 1:5d}  RSS {samples[-1][2]:7.0f} MB  {samples[-1][3]:6.0f} s", flush=True)

    print(f"mapping {n} frames of {log_path} ({args.method}); RSS before: {baseline:.0f} MB", flush=True)
    result = MappingPipeline(log, config, load_fingerprinter(args.method), out=workdir / "map", on_frame=on_frame).run()
    after = rss_mb()

    rss = np.array([s[2] for s in samples])
    half = len(rss) // 2
    growth_per_frame = (rss[-1] - rss[half - 1]) / max(samples[-1][1] - samples[half - 1][1], 1) if half else float("nan")
    print()
    print(f"frames {n}, keyframes {len(result.keyframes)}, loops accepted {result.loops_accepted}, {result.hz:.1f} Hz")
    for percent in (25, 50, 75, 100):
        nearest = min(samples, key=lambda s: abs(s[0] - percent))
        print(f"RSS at {percent:3d} % (frame {nearest[1]:5d}): {nearest[2]:7.0f} MB")
    print(f"RSS after saving the map: {after:.0f} MB; peak RSS of the process: {peak_mb():.0f} MB")
    print(f"growth over the second half: {1e3 * growth_per_frame:.1f} kB/frame; "
          f"one raw scan is {1e3 * scan_mb:.0f} kB, so keeping every scan would add {scan_mb * n:.0f} MB")  # fmt: skip
    print(f"ratio growth / raw scan: {growth_per_frame / scan_mb:.3f} (1.0 = every raw scan kept)")
    if result.warnings:
        print(f"{len(result.warnings)} odometry warnings, e.g. {result.warnings[0]}")
    print(f"(work folder {workdir})")


if __name__ == "__main__":
    main()
