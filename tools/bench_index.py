"""Fingerprint index at fleet scale: single-query time, build time, memory and recall@1 of every
``locnet.index.FingerprintIndex`` backend (kdtree, faiss exact, faiss HNSW) for 1e4 to 1e6 keyframes.

Fingerprints are the default fingerprinter's (``map.fingerprint_method``) or ``--method``'s. Real ones first: the
scans of two sessions of the simulated town (``--frames`` of the route, session 0 the mapping drive, session 1 the
later drive with a shifted driving line and a changed world; simulated once into tools/output/bench_logs). A
fleet's map is then drawn to match their statistics: ``n / --visits`` places, session 0's real fingerprints plus
new places drawn from a Gaussian with the real fingerprints' mean and covariance, and each keyframe a place plus a
revisit change drawn from a Gaussian with the covariance of (session 1 - session 0) fingerprints at the same route
pose. Queries, one at a time as the relocalizer asks: session 1's real fingerprints, then fresh revisits of random
places up to ``--queries``. recall@1: the share of queries whose nearest keyframe is the exact one (faiss IndexFlatL2);
memory: the index object serialized, its data included. Ratios are to the kd-tree in the same run.

    .venv/bin/python tools/bench_index.py                      # 1e4 to 1e6; ~20 min at load 10 on 2 cores
    .venv/bin/python tools/bench_index.py --sizes 1e4,1e5 --queries 1000
    .venv/bin/python tools/bench_index.py --sizes 1e4,1e6 --method locnet++sc --out tools/output/bench_index_locnet++sc.md
"""

from __future__ import annotations

import argparse
import gc
import os
import time
from pathlib import Path

import numpy as np

from locnet import index as fingerprint_index
from locnet.index import FingerprintIndex
from slam.benchmarks.harness import load_average, simulated_log
from slam.benchmarks.stages import FaissIVF, Section, _nearest, index_mib, median_p95, timings_ms, write_report
from slam.config import load_config
from slam.datasets.scans import iter_frames
from slam.fingerprints import load_fingerprinter

OUTPUT = Path(__file__).resolve().parent / "output"
LOGS = OUTPUT / "bench_logs"


def real_fingerprints(route: str, frames: str, method: str, config) -> tuple[np.ndarray, np.ndarray, str]:
    """``method``'s fingerprints of sessions 0 and 1 over the same route poses (cached next to the logs)."""
    fingerprinter = load_fingerprinter(method, config.map.weights, config)
    weights = (fingerprinter.weights_sha256 or "none")[:12]
    cache = LOGS / f"bench_index_{route}_{frames.replace(':', '-')}_{fingerprinter.method}_{weights}.npz"
    if cache.is_file():
        stored = np.load(cache)
        return stored["s0"], stored["s1"], fingerprinter.method
    sessions = []
    for session in (0, 1):
        log = simulated_log(LOGS, route, frames, config, session=session, isolate=True)
        print(f"fingerprinting {len(log)} scans of {log.path} ({fingerprinter.method}) ...", flush=True)
        rows = [fingerprinter(frame) for _, frame in iter_frames(log, config.data.on_bad_frame)]
        sessions.append(np.stack(rows).astype(np.float32))
    count = min(len(s) for s in sessions)
    np.savez(cache, s0=sessions[0][:count], s1=sessions[1][:count])
    return sessions[0][:count], sessions[1][:count], fingerprinter.method


class FleetFingerprints:
    """Keyframes and queries drawn to match the real fingerprints' statistics (see the module docstring)."""

    def __init__(self, session0: np.ndarray, session1: np.ndarray, rng: np.random.Generator):
        self.real, self.later, self.rng = session0.astype(np.float64), session1.astype(np.float64), rng
        self.mean, self.cov = self.real.mean(axis=0), np.cov(self.real, rowvar=False)
        self.revisit_cov = np.cov(self.later - self.real, rowvar=False)
        self.places = self.real

    def revisits(self, places: np.ndarray) -> np.ndarray:
        change = self.rng.multivariate_normal(np.zeros(len(self.mean)), self.revisit_cov, len(places))
        return (places + change).astype(np.float32)

    def keyframes(self, n: int, visits: int) -> np.ndarray:
        count = max(len(self.real), n // visits)
        drawn = self.rng.multivariate_normal(self.mean, self.cov, count - len(self.real))
        self.places = np.vstack([self.real, drawn])
        return self.revisits(self.places[np.arange(n) % count])

    def queries(self, count: int) -> np.ndarray:
        fresh = self.revisits(self.places[self.rng.integers(0, len(self.places), max(0, count - len(self.later)))])
        return np.vstack([self.later.astype(np.float32), fresh])[:count]


def measure(build, data: np.ndarray, queries: np.ndarray, exact: np.ndarray) -> dict:
    gc.collect()
    started = time.perf_counter()
    index = build(data)
    build_s = time.perf_counter() - started
    return {"index": index, "build_s": build_s, "mib": index_mib(index), **timed(index, queries, exact)}


def timed(index, queries: np.ndarray, exact: np.ndarray) -> dict:
    import faiss

    threads = faiss.omp_get_max_threads()
    faiss.omp_set_num_threads(1)  # one query at a time: OpenMP threads only add overhead (and spin on a busy machine)
    try:
        ms, results = timings_ms(lambda q: _nearest(index, q, k=1)[0], list(queries))
    finally:
        faiss.omp_set_num_threads(threads)
    median, p95 = median_p95(1e3 * ms)
    return {"median_us": median, "p95_us": p95, "recall": float(np.mean(np.array(results) == exact))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", default="1e4,1e5,3e5,1e6", help="keyframe counts, comma-separated")
    parser.add_argument("--queries", type=int, default=1000, help="single queries timed per backend and size")
    parser.add_argument("--route", default="town")
    parser.add_argument("--frames", default="::4", help="route poses of the real sessions (A:B:STEP)")
    parser.add_argument("--visits", type=int, default=10, help="keyframes per place: sessions over the same streets")
    parser.add_argument("--ef-search", default="16,32,64,128", help="HNSW efSearch values timed on one graph")
    parser.add_argument("--method", help="fingerprint method (default: the config's, map.fingerprint_method)")
    parser.add_argument("--out", type=Path, default=OUTPUT / "bench_index.md")
    args = parser.parse_args()
    import faiss

    config = load_config()
    sizes = [int(float(s)) for s in args.sizes.split(",")]
    ef_values = [int(e) for e in args.ef_search.split(",")]
    method = args.method or config.map.fingerprint_method
    session0, session1, method = real_fingerprints(args.route, args.frames, method, config)
    print(
        f"{len(session0)} real {method} fingerprints per session, {session0.shape[1]}-d; {load_average()}", flush=True
    )
    fleet = FleetFingerprints(session0, session1, np.random.default_rng(0))
    m, efc, efs = fingerprint_index.HNSW_M, fingerprint_index.HNSW_EF_CONSTRUCTION, fingerprint_index.HNSW_EF_SEARCH
    section = Section(
        f"Fingerprint index, {method} ({session0.shape[1]}-d), one query at a time, k=1",
        ["keyframes", "backend", "build s", "memory MiB", "query median us", "query p95 us", "median / kdtree",
         "recall@1", "load (1 min)"],
        note=f"faiss {faiss.__version__}: builds with {faiss.omp_get_max_threads()} OpenMP threads (its default), "
        "queries with 1 (as `locnet-slam bench`; with 2, single exact faiss queries stalled on the loaded machine); "
        f"HNSW M {m}, efConstruction {efc}; the product's efSearch is {efs} (`hnsw` in the config). Keyframes: "
        f"{args.visits} per place; places: {len(session0)} real plus Gaussian draws; queries: "
        f"{min(args.queries, len(session1))} real session-1 fingerprints plus fresh revisits, {args.queries} in all. "
        f"Command: `.venv/bin/python tools/bench_index.py --sizes {args.sizes} --queries {args.queries}"
        f"{f' --method {args.method}' if args.method else ''}`.",
    )  # fmt: skip
    for n in sizes:
        data, queries = fleet.keyframes(n, args.visits), None
        queries = fleet.queries(args.queries)
        flat = FingerprintIndex(data, "faiss")
        exact = flat.query(queries, k=1)[1][:, 0]  # the exact nearest keyframe of every query, in one batch
        rows = {
            "kdtree (scipy cKDTree)": measure(FingerprintIndex, data, queries, exact),
            "faiss (IndexFlatL2, exact)": measure(lambda f: FingerprintIndex(f, "faiss"), data, queries, exact),
        }
        rows["faiss IVFFlat (as `locnet-slam bench`; not a backend)"] = measure(FaissIVF, data, queries, exact)
        hnsw = measure(lambda f: FingerprintIndex(f, "hnsw"), data, queries, exact)
        for ef in ef_values:
            hnsw["index"]._faiss.hnsw.efSearch = ef
            rows[f"hnsw (HNSW, efSearch {ef}{', default' if ef == efs else ''})"] = {
                **hnsw,
                **timed(hnsw["index"], queries, exact),
            }
        baseline = rows["kdtree (scipy cKDTree)"]["median_us"]
        for name, row in rows.items():
            section.add(
                f"{n:.0e}", name, f"{row['build_s']:.2f}", f"{row['mib']:.1f}", f"{row['median_us']:.0f}",
                f"{row['p95_us']:.0f}", f"{row['median_us'] / baseline:.2f}", f"{row['recall']:.3f}",
                f"{os.getloadavg()[0]:.1f}",
            )  # fmt: skip
            print(" | ".join(section.rows[-1]), flush=True)
        del rows, hnsw, flat, data
    header = f"# Fingerprint index at fleet scale\n\n{load_average()} at the end; {os.cpu_count()} cores."
    write_report(args.out, header, [section])
    print(f"\n{section.markdown()}\n\nwritten to {args.out}")


if __name__ == "__main__":
    main()
