"""LocNet speed figures on the real KITTI scans: representation, batched inference, index, baselines.

Usage: .venv/bin/python tools/bench_locnet.py [--weights W]
Targets: representation < 2 ms per ~120k-point HDL-64 scan on one core; batched inference < 1 ms per scan.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core for the numpy parts

import numpy as np
import torch

from locnet.baselines import scan_context as sc
from locnet.baselines.esf import esf
from locnet.baselines.fast_histogram import fast_histogram
from locnet.baselines.spin_image import spin_image
from locnet.index import FingerprintIndex
from locnet.inference import DEFAULT_WEIGHTS, load_fingerprinter
from locnet.representation import ring_histograms
from slam.datasets.rings import recover_rings

KITTI = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "kitti" / "sequences" / "00" / "velodyne"


def best_ms(fn, repeat: int = 7, number: int = 5) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        for _ in range(number):
            fn()
        times.append((time.perf_counter() - start) / number)
    return 1e3 * min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--weights", type=Path, default=DEFAULT_WEIGHTS)
    args = parser.parse_args()
    scans = []
    for path in sorted(KITTI.glob("*.bin")):
        points = np.fromfile(path, dtype=np.float32).reshape(-1, 4)[:, :3].astype(np.float64)
        scans.append((points, recover_rings(points, expected_rings=64)[0]))
    if not scans:
        raise SystemExit(f"no KITTI scans under {KITTI}")
    rng = np.random.default_rng(0)
    print(f"{len(scans)} real KITTI scans, mean {np.mean([len(p) for p, _ in scans]):.0f} points")
    torch.set_num_threads(1)
    fingerprinter = load_fingerprinter("locnet", args.weights)
    shipped = fingerprinter.representation  # the representation the weights were trained on
    for rows in ("beam", "elevation"):
        config = shipped.model_copy(update={"ring_rows": rows})
        ordered = np.mean([best_ms(lambda: ring_histograms(p, r, config)) for p, r in scans])
        used = " (the weights')" if rows == shipped.ring_rows else ""
        print(f"representation, rows by {rows:9s}, scan order: {ordered:6.2f} ms/scan (target < 2 ms){used}")
        if rows == shipped.ring_rows:
            shuffled = []
            for p, r in scans:
                perm = rng.permutation(len(p))
                shuffled.append(best_ms(lambda: ring_histograms(p[perm], r[perm], config), repeat=3))
            print(f"representation, rows by {rows:9s}, shuffled  : {np.mean(shuffled):6.2f} ms/scan "
                  f"(ratio {np.mean(shuffled) / ordered:.1f}x)")  # fmt: skip

    images = np.stack([fingerprinter.representation_of(p, r) for p, r in scans] * 26)[:256]
    single = best_ms(lambda: fingerprinter.batch_representations(images[:1]), repeat=5)
    batched = best_ms(lambda: fingerprinter.batch_representations(images), repeat=3, number=1) / len(images)
    print(
        f"LocNet inference, 1 thread : {single:6.2f} ms single scan, {batched:6.2f} ms/scan batched x{len(images)} "
        f"(target < 1 ms; weights {args.weights.name}, {fingerprinter.weights_sha256[:12]})"
    )

    database = rng.normal(size=(5000, fingerprinter.dim)).astype(np.float32)
    index = FingerprintIndex(database)
    queries = rng.normal(size=(1000, fingerprinter.dim)).astype(np.float32)
    print(
        f"kd-tree query (5000 x {fingerprinter.dim}-d, k=5): "
        f"{best_ms(lambda: index.query(queries, 5), repeat=3, number=1) / len(queries) * 1e3:6.1f} us/query"
    )
    points = scans[0][0]
    for name, fn in (("fast-histogram", fast_histogram), ("spin-image", spin_image), ("esf", esf),
                     ("scan-context", sc.scan_context)):  # fmt: skip
        print(f"baseline {name:15s}: {best_ms(lambda: fn(points), repeat=3):6.2f} ms/scan")


if __name__ == "__main__":
    main()
