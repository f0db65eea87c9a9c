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

A re-ranked fingerprint (``locnet++rerank``, the default) is indexed as the product does: the backend searches its
LocNet++ values and ranks the shortlist again with the Scan Context grid (``FleetFingerprints`` says how grids are
drawn); its recall@1 compares with the exact shortlist re-ranked, and one more row builds the hnsw index over a
memory-mapped ``fingerprints.npy``, as ``relocalize`` does on a loaded map (a temporary file of the whole map in
tools/output/bench_logs: 4.6 GiB at 1e6).

    .venv/bin/python tools/bench_index.py                      # 1e4 to 1e6 (1e4, 1e5, 1e6: 5 min at load 1.7)
    .venv/bin/python tools/bench_index.py --sizes 1e4,1e5 --queries 1000
    .venv/bin/python tools/bench_index.py --sizes 1e4,1e6 --method locnet++sc --out tools/output/bench_index_locnet++sc.md
"""

from __future__ import annotations

import argparse
import gc
import mmap
import os
import pickle
import time
from pathlib import Path

import numpy as np

from locnet import index as fingerprint_index
from locnet.baselines import scan_context as sc
from locnet.index import FingerprintIndex
from locnet.inference import Fingerprinter
from slam.benchmarks.harness import load_average, simulated_log
from slam.benchmarks.stages import FaissIVF, Section, _nearest, index_mib, median_p95, timings_ms, write_report
from slam.config import load_config
from slam.datasets.scans import iter_frames
from slam.fingerprints import load_fingerprinter

OUTPUT = Path(__file__).resolve().parent / "output"
LOGS = OUTPUT / "bench_logs"
DRAW_CHUNK = 100_000  # keyframes drawn at a time: bounds the float64 temporaries at 1e6 keyframes of 1232 values


def real_fingerprints(route: str, frames: str, method: str, config) -> tuple[np.ndarray, np.ndarray, Fingerprinter]:
    """``method``'s fingerprints of sessions 0 and 1 over the same route poses (cached next to the logs)."""
    fingerprinter = load_fingerprinter(method, config.map.weights, config)
    weights = (fingerprinter.weights_sha256 or "none")[:12]
    cache = LOGS / f"bench_index_{route}_{frames.replace(':', '-')}_{fingerprinter.method}_{weights}.npz"
    if cache.is_file():
        stored = np.load(cache)
        return stored["s0"], stored["s1"], fingerprinter
    sessions = []
    for session in (0, 1):
        log = simulated_log(LOGS, route, frames, config, session=session, isolate=True)
        print(f"fingerprinting {len(log)} scans of {log.path} ({fingerprinter.method}) ...", flush=True)
        rows = [fingerprinter(frame) for _, frame in iter_frames(log, config.data.on_bad_frame)]
        sessions.append(np.stack(rows).astype(np.float32))
    count = min(len(s) for s in sessions)
    np.savez(cache, s0=sessions[0][:count], s1=sessions[1][:count])
    return sessions[0][:count], sessions[1][:count], fingerprinter


class FleetFingerprints:
    """Keyframes and queries drawn to match the real fingerprints' statistics (see the module docstring).

    A re-ranked fingerprint (``head`` < d values searched, the rest a Scan Context grid of ``RINGS`` x ``SECTORS``)
    draws only its searched values from the Gaussians: a new place's grid takes each ring from a random real place,
    turned by its own random column shift, and a revisit adds to each cell Gaussian noise with that cell's spread
    of (session 1 - session 0) where the cell is occupied, clipped at 0 (a cell holds a height, 0 when empty)."""

    def __init__(self, session0: np.ndarray, session1: np.ndarray, rng: np.random.Generator, head: int | None = None):
        self.head = head or session0.shape[1]
        self.real, self.later, self.rng = session0.astype(np.float64), session1.astype(np.float64), rng
        real, later = self.real[:, : self.head], self.later[:, : self.head]
        self.mean, self.cov = real.mean(axis=0), np.cov(real, rowvar=False)
        self.revisit_cov = np.cov(later - real, rowvar=False)
        self.grid_noise = (session1[:, self.head :] - session0[:, self.head :]).std(axis=0).astype(np.float32)
        self.places = session0.astype(np.float32)

    def revisits(self, places: np.ndarray) -> np.ndarray:
        out = np.empty(places.shape, np.float32)
        for s in range(0, len(places), DRAW_CHUNK):
            rows = places[s : s + DRAW_CHUNK]
            change = self.rng.multivariate_normal(np.zeros(self.head), self.revisit_cov, len(rows))
            out[s : s + len(rows), : self.head] = rows[:, : self.head] + change
            if self.head < places.shape[1]:
                grid = rows[:, self.head :]
                noise = self.rng.standard_normal(grid.shape, dtype=np.float32) * self.grid_noise
                out[s : s + len(rows), self.head :] = np.where(grid > 0, np.maximum(grid + noise, 0.0), 0.0)
        return out

    def keyframes(self, n: int, visits: int) -> np.ndarray:
        count = max(len(self.real), n // visits)
        drawn = np.empty((count - len(self.real), self.real.shape[1]), np.float32)
        drawn[:, : self.head] = self.rng.multivariate_normal(self.mean, self.cov, len(drawn))
        if self.head < self.real.shape[1]:
            grids = self.real[:, self.head :].astype(np.float32).reshape(len(self.real), sc.RINGS, sc.SECTORS)
            ring = np.arange(sc.RINGS)
            for s in range(0, len(drawn), DRAW_CHUNK):
                rows = len(drawn[s : s + DRAW_CHUNK])
                source = self.rng.integers(0, len(grids), (rows, sc.RINGS))
                shift = self.rng.integers(0, sc.SECTORS, (rows, sc.RINGS))
                sector = (np.arange(sc.SECTORS) + shift[..., None]) % sc.SECTORS
                drawn[s : s + rows, self.head :] = grids[source[..., None], ring[None, :, None], sector].reshape(
                    rows, -1
                )
        self.places = np.vstack([self.real.astype(np.float32), drawn])
        return self.revisits(self.places[np.arange(n) % count])

    def queries(self, count: int) -> np.ndarray:
        fresh = self.revisits(self.places[self.rng.integers(0, len(self.places), max(0, count - len(self.later)))])
        return np.vstack([self.later.astype(np.float32), fresh])[:count]


def measure(build, data: np.ndarray, queries: np.ndarray, exact: np.ndarray) -> dict:
    gc.collect()
    started = time.perf_counter()
    index = build(data)
    build_s = time.perf_counter() - started
    return {"index": index, "build_s": build_s, "mib": memory_mib(index), **timed(index, queries, exact)}


def memory_mib(index, in_memory: bool = True) -> float:
    """``index_mib``; of a re-ranked index, its searched part serialized plus its whole fingerprints when they are in
    memory (``in_memory``): the re-rank distance is a method of the fingerprinter (its network), not the index's
    data."""
    if not isinstance(index, FingerprintIndex) or index.rerank is None:
        return index_mib(index)
    parts = {name: value for name, value in vars(index).items() if name not in ("rerank", "fingerprints")}
    held = len(pickle.dumps(parts, protocol=pickle.HIGHEST_PROTOCOL))
    return (held + (index.fingerprints.nbytes if in_memory else 0)) / 2**20


def measure_memory_mapped(data: np.ndarray, rerank, queries: np.ndarray, exact: np.ndarray) -> tuple[dict, dict]:
    """The hnsw index as ``relocalize`` builds it over a loaded map: on ``fingerprints.npy`` memory-mapped
    (``slam.map_io``). Memory: what it holds besides the file, serialized; the grids stay in the file. Timed twice:
    warm (the file was just written, so it is in the page cache), then cold (its pages dropped from this process
    and from the page cache: each query's grids come from the disk)."""
    path = LOGS / "bench_index_fingerprints.npy"
    np.save(path, data)
    try:
        mapped = np.load(path, mmap_mode="r")
        gc.collect()
        started = time.perf_counter()
        index = FingerprintIndex(mapped, "hnsw", rerank=rerank)
        build_s = time.perf_counter() - started
        if not np.shares_memory(index.fingerprints, mapped):
            raise RuntimeError("the index copied the memory-mapped fingerprints")
        built = {"index": index, "build_s": build_s, "mib": memory_mib(index, in_memory=False)}
        warm = built | timed(index, queries, exact)
        # The kernel keeps a page in the cache while a process maps it: unmap them here first (numpy keeps the
        # mapping as ``_mmap``), then drop the file's pages from the cache.
        mapped._mmap.madvise(mmap.MADV_DONTNEED)
        with path.open("rb") as handle:
            os.posix_fadvise(handle.fileno(), 0, 0, os.POSIX_FADV_DONTNEED)
        return warm, built | timed(index, queries, exact)
    finally:
        path.unlink()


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
    parser.add_argument("--out", type=Path, help="the Markdown report (default: tools/output/bench_index_METHOD.md)")
    args = parser.parse_args()
    import faiss

    config = load_config()
    sizes = [int(float(s)) for s in args.sizes.split(",")]
    ef_values = [int(e) for e in args.ef_search.split(",")]
    session0, session1, fingerprinter = real_fingerprints(
        args.route, args.frames, args.method or config.map.fingerprint_method, config
    )
    method, rerank = fingerprinter.method, fingerprinter.rerank
    out = args.out or OUTPUT / f"bench_index_{method}.md"
    searched = rerank.index_dims if rerank else session0.shape[1]
    print(
        f"{len(session0)} real {method} fingerprints per session, {session0.shape[1]}-d ({searched} searched); "
        f"{load_average()}",
        flush=True,
    )
    fleet = FleetFingerprints(session0, session1, np.random.default_rng(0), head=searched)
    m, efc, efs = fingerprint_index.HNSW_M, fingerprint_index.HNSW_EF_CONSTRUCTION, fingerprint_index.HNSW_EF_SEARCH
    reranked = (
        f" Re-ranked as the product does: each backend searches the first {searched} values and its "
        f"{rerank.shortlist} nearest are ranked again over all {session0.shape[1]} (`locnet.index.Rerank`); memory is "
        "the searched part serialized plus the whole fingerprints (memory-mapped: without them, left in the file and read "
        "through the page cache); recall@1 here is the share of queries answered by "
        "the keyframe that the exact shortlist (faiss IndexFlatL2 on the searched values) gives after the same re-rank."
        if rerank
        else ""
    )
    section = Section(
        f"Fingerprint index, {method} ({session0.shape[1]}-d{f', {searched} searched' if rerank else ''}), "
        "one query at a time, k=1",
        ["keyframes", "backend", "build s", "memory MiB", "query median us", "query p95 us", "median / kdtree",
         "recall@1", "load (1 min)"],
        note=f"faiss {faiss.__version__}: builds with {faiss.omp_get_max_threads()} OpenMP threads (its default), "
        "queries with 1 (as `locnet-slam bench`; with 2, single exact faiss queries stalled on the loaded machine); "
        f"HNSW M {m}, efConstruction {efc}; the product's efSearch is {efs} (`hnsw` in the config). Keyframes: "
        f"{args.visits} per place; places: {len(session0)} real plus drawn ones; queries: "
        f"{min(args.queries, len(session1))} real session-1 fingerprints plus fresh revisits, {args.queries} in all."
        f"{reranked} Command: `.venv/bin/python tools/bench_index.py --sizes {args.sizes} --queries {args.queries}"
        f"{f' --method {args.method}' if args.method else ''}`.",
    )  # fmt: skip
    for n in sizes:
        data = fleet.keyframes(n, args.visits)
        queries = fleet.queries(args.queries)
        flat = FingerprintIndex(data, "faiss", rerank=rerank)
        exact = flat.query(queries, k=1)[1][:, 0]  # the exact nearest keyframe of every query, in one batch
        rows = {
            "kdtree (scipy cKDTree)": measure(lambda f: FingerprintIndex(f, rerank=rerank), data, queries, exact),
            "faiss (IndexFlatL2, exact)": measure(
                lambda f: FingerprintIndex(f, "faiss", rerank=rerank), data, queries, exact
            ),
        }
        if rerank is None:  # not a backend: a re-ranked index has no IVF
            rows["faiss IVFFlat (as `locnet-slam bench`; not a backend)"] = measure(FaissIVF, data, queries, exact)
        hnsw = measure(lambda f: FingerprintIndex(f, "hnsw", rerank=rerank), data, queries, exact)
        for ef in ef_values:
            hnsw["index"]._faiss.hnsw.efSearch = ef
            rows[f"hnsw (HNSW, efSearch {ef}{', default' if ef == efs else ''})"] = {
                **hnsw,
                **timed(hnsw["index"], queries, exact),
            }
        del hnsw
        if rerank is not None:
            warm, cold = measure_memory_mapped(data, rerank, queries, exact)
            rows[f"hnsw (efSearch {efs}) over fingerprints.npy memory-mapped, as a loaded map, page cache warm"] = warm
            rows["... the same, page cache cold (each query's grids read from the disk)"] = cold
        baseline = rows["kdtree (scipy cKDTree)"]["median_us"]
        for name, row in rows.items():
            section.add(
                f"{n:.0e}", name, f"{row['build_s']:.2f}", f"{row['mib']:.1f}", f"{row['median_us']:.0f}",
                f"{row['p95_us']:.0f}", f"{row['median_us'] / baseline:.2f}", f"{row['recall']:.3f}",
                f"{os.getloadavg()[0]:.1f}",
            )  # fmt: skip
            print(" | ".join(section.rows[-1]), flush=True)
        del rows, flat, data
    header = f"# Fingerprint index at fleet scale\n\n{load_average()} at the end; {os.cpu_count()} cores."
    write_report(out, header, [section])
    print(f"\n{section.markdown()}\n\nwritten to {out}")


if __name__ == "__main__":
    main()
