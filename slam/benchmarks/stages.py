"""``locnet-slam bench``: what a user asks before adopting locnet-slam: per-stage cost, scaling, and peers, each
against a baseline measured in the same run.

1. Stages on simulated HDL-64 scans of the built-in town: median and p95 ms of representation, fingerprint
   inference, kd-tree query, loop verification, iSAM2 update, MCL update and ICP tracking, each next to
   KISS-ICP's own per-frame time (``harness.odometry_only``) and the 100 ms sensor period; end-to-end Hz and
   peak RSS of ``map`` and ``relocalize`` (``MappingPipeline``, ``RelocalizationPipeline``).
2. Scaling: single-query latency, build time and memory of the fingerprint index from 1e3 to 1e6
   fingerprints (tiled real fingerprints plus noise) for brute-force numpy (baseline), scipy cKDTree,
   faiss IndexFlatL2 and faiss IVF; mapping time per stage versus route length.
3. Peers on the same sequence, under the fair protocol of ``slam.benchmarks.harness``: KISS-ICP odometry,
   KISS-SLAM, MapClosures: ATE, loops, true loops, Hz, each as a ratio to ours.

The machine may be shared: the load average is printed next to the figures. Simulated logs are cached in
``bench_logs`` next to the report.

    locnet-slam bench --quick          # ~3 min once the logs are cached
    locnet-slam bench                  # full, ~20 min
"""

from __future__ import annotations

import gc
import os
import pickle
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from locnet.evaluate import LABELS
from locnet.index import FingerprintIndex
from slam.benchmarks.harness import (
    OdometryRun,
    count_true_loops,
    load_average,
    mapping_loops,
    odometry_only,
    peak_rss,
    read_into_page_cache,
    simulated_log,
    trajectory_figures,
)
from slam.benchmarks.peers import PEERS
from slam.config import PipelineConfig, load_config, save_config
from slam.datasets.base import SubsetLog
from slam.fingerprints import load_fingerprinter
from slam.map_io import load_prior_map
from slam.mapping import MappingPipeline, MappingResult
from slam.pose_graph import PoseGraph
from slam.relocalization import PoseTracker, RelocalizationPipeline, Relocalizer, submap_source
from slam.threads import frame_loop_threads
from slam.types import LoopCandidate, inv, yaw_of
from slam.verification import LoopVerifier

OUTPUT = Path("tools/output")  # the source tree's results folder, relative to the working directory
SENSOR_PERIOD_MS = 100.0  # HDL-64 at 10 Hz
REPRESENTATIONS = {
    "locnet": "ring histograms",
    "locnet++": "ring histograms + Scan Context grid",
    "locnet++sc": "ring histograms + Scan Context grid and its spectrum",
    "locnet++rerank": "ring histograms + Scan Context grid, the grid kept for re-ranking",
}


@dataclass(frozen=True)
class Mode:
    name: str
    route: str
    map_frames: str  # A:B:STEP of the mapping drive (session 0); STEP 3 drives the town at 3x speed
    reloc_frames: str  # of the relocalization drive (session 1)
    lengths: tuple[int, ...]  # mapping prefixes for the route-length scaling; the last is the whole log
    index_sizes: tuple[int, ...]
    verifications: int  # loop candidates re-verified for the timing
    tracking_frames: int


# The whole town at the full 10 Hz rate (1617 frames, 1.6 km): revisits in both directions. Every pose, because
# the peers deskew with their own constant-velocity model, which a frame-thinned log breaks (slam.benchmarks.peers).
FULL = Mode("full", "town", "0:1617", "0:200", (400, 800, 1617), (10**3, 10**4, 10**5, 10**6), 12, 60)
QUICK = Mode("quick", "town", "0:240", "0:60", (80, 160, 240), (10**3, 10**4, 10**5), 3, 15)


class Section:
    """One result table: rendered with rich on the console and as Markdown in the report."""

    def __init__(self, title: str, columns: list[str], note: str = ""):
        self.title, self.columns, self.note, self.rows = title, columns, note, []

    def add(self, *cells) -> None:
        self.rows.append([str(c) for c in cells])

    def rich(self) -> Table:
        table = Table(title=self.title, caption=self.note or None, caption_justify="left")
        for column in self.columns:
            table.add_column(column)
        for row in self.rows:
            table.add_row(*row)
        return table

    def markdown(self) -> str:
        lines = [f"### {self.title}", ""]
        lines.append("| " + " | ".join(self.columns) + " |")
        lines.append("|" + "---|" * len(self.columns))
        lines += ["| " + " | ".join(row) + " |" for row in self.rows]
        return "\n".join(lines + ([f"\n{self.note}"] if self.note else []))


# --- measurement helpers ------------------------------------------------------------------------------------


def timings_ms(fn: Callable, inputs) -> tuple[np.ndarray, list]:
    """Per-call wall time (ms) of fn over the inputs, and its results."""
    times, results = [], []
    for item in inputs:
        started = time.perf_counter()
        results.append(fn(*item) if isinstance(item, tuple) else fn(item))
        times.append(1e3 * (time.perf_counter() - started))
    return np.array(times), results


def median_p95(ms: np.ndarray) -> tuple[float, float]:
    return float(np.median(ms)), float(np.percentile(ms, 95))


def cached_log(logs: Path, route: str, session: int, frames: str, config: PipelineConfig):
    log = simulated_log(logs, route, frames, config, session)
    read_into_page_cache(log.path)  # every system below then reads it from memory, the baseline included
    return log


# --- 1. stages ----------------------------------------------------------------------------------------------


def verification_inputs(result: MappingResult, count: int, verifier: LoopVerifier) -> tuple[list, str]:
    """Loop candidates to re-verify: the run's own (real candidates) first, then keyframe pairs 3 apart
    (neighbours 1 apart: overlapping submaps that pass the cheap gates, so the costly stability check runs).
    Each submap is prepared inside the timed call, from its keyframe's normals, as mapping does."""
    keyframes = result.keyframes
    travel = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(result.odometry_poses[:, :3, 3], axis=0), axis=1))]
    pairs = [(loop.query, loop.match) for loop in result.loops][:count]
    real = len(pairs)
    pairs += [(q, q - 1) for q in range(1, len(keyframes), max(1, len(keyframes) // count))][: count - real]
    inputs = []
    for q, m in pairs:
        query, match = keyframes[q], keyframes[m]
        predicted = inv(result.odometry_poses[match.frame_index]) @ result.odometry_poses[query.frame_index]
        travelled = float(travel[query.frame_index] - travel[match.frame_index])
        submaps = [partial(verifier.prepare, kf.submap, kf.normals) for kf in (query, match)]
        inputs.append((LoopCandidate(q, m, 0.0), *submaps, predicted, travelled))
    return inputs, f"{real} candidates of the run + {len(pairs) - real} neighbouring keyframe pairs"


def isam2_updates(
    keyframe_poses: np.ndarray, config: PipelineConfig, loop_every: int = 20
) -> tuple[np.ndarray, np.ndarray]:
    """Per-keyframe iSAM2 update times (ms) replaying the keyframes, without and with a loop factor (a loop to
    the keyframe 10 back every ``loop_every``, at its odometry relative pose)."""
    graph = PoseGraph(config.graph)
    plain, with_loop = [], []
    for i, pose in enumerate(keyframe_poses):
        graph.add_keyframe(pose)
        loop = i >= 10 and i % loop_every == 0
        if loop:
            graph.add_loop(i, i - 10, inv(keyframe_poses[i - 10]) @ pose)
        started = time.perf_counter()
        graph.update(loop_added=loop)
        (with_loop if loop else plain).append(1e3 * (time.perf_counter() - started))
    return np.array(plain), np.array(with_loop)


def mcl_and_query(prior, reloc_fingerprints: np.ndarray, deltas: np.ndarray, config: PipelineConfig, rerank=None):
    """Per-frame times (ms) of the kd-tree match and of the MCL update (predict + weight + resample); ``rerank``:
    the fingerprinter's."""
    # The keyframe submaps as ICP targets, as `relocalize` uses them.
    relocalizer = Relocalizer(
        prior.keyframe_poses, prior.fingerprints, prior.map_cloud, config.reloc, submap_source(prior), rerank
    )
    query_ms, matches = timings_ms(relocalizer.match, [(f,) for f in reloc_fingerprints])
    steps = [
        (None if i == 0 else (d[0, 3], d[1, 3], yaw_of(d)), observed)
        for i, (d, (observed, _)) in enumerate(zip(deltas, matches))
    ]
    mcl_ms, _ = timings_ms(relocalizer.filter.step, steps)
    return query_ms, mcl_ms, relocalizer


def tracking_ms(
    relocalizer: Relocalizer, log, odometry_poses: np.ndarray, start_pose: np.ndarray, count: int, config
) -> np.ndarray:
    """Per-frame ICP tracking against the map (its keyframe submaps), replaying the mapping log (the map's own frame)."""
    tracker = PoseTracker(relocalizer.registration, config.reloc, start_pose)
    inputs = [
        (log[i].points, inv(odometry_poses[i - 1]) @ odometry_poses[i]) for i in range(1, min(count + 1, len(log)))
    ]
    ms, _ = timings_ms(tracker.track, inputs)
    return ms


def stage_section(mode: Mode, config, fingerprinter, log, reloc_log, out_dir: Path) -> tuple[Section, Section, dict]:
    """Runs the per-stage timings and the end-to-end map / relocalize runs; returns both tables and the
    shared results (the mapping result is reused by the scaling and peer sections)."""
    kiss = odometry_only(log, config)
    kiss_median, _ = median_p95(kiss.frame_ms)

    images_ms, images = timings_ms(
        lambda frame: fingerprinter.representation_of(frame.points, frame.ring), (log[i] for i in range(len(log)))
    )
    inference_ms, fingerprints = timings_ms(fingerprinter.infer, [(image,) for image in images])

    map_dir = out_dir / "map"
    mapping, map_rss = peak_rss(MappingPipeline(log, config, fingerprinter, out=map_dir).run)
    prior = load_prior_map(map_dir)

    verifier = LoopVerifier(config.verification)
    inputs, verification_note = verification_inputs(mapping, mode.verifications, verifier)
    verify_ms, closures = timings_ms(verifier.verify, inputs)

    keyframe_odometry = np.stack([mapping.odometry_poses[kf.frame_index] for kf in mapping.keyframes])
    isam_ms, isam_loop_ms = isam2_updates(keyframe_odometry, config)

    reloc_fingerprints = np.stack([fingerprinter(reloc_log[i]) for i in range(len(reloc_log))])
    deltas = odometry_only(reloc_log, config).deltas
    query_ms, mcl_ms, relocalizer = mcl_and_query(prior, reloc_fingerprints, deltas, config, fingerprinter.rerank)
    track_ms = tracking_ms(relocalizer, log, mapping.odometry_poses, mapping.poses[0], mode.tracking_frames, config)

    reloc_pipeline = RelocalizationPipeline(reloc_log, prior, config, fingerprinter)
    started = time.perf_counter()
    reloc, reloc_rss = peak_rss(reloc_pipeline.run)
    reloc_seconds = time.perf_counter() - started

    stages = Section(
        f"Per-stage cost on simulated HDL-64 scans ({len(log)} frames, ~{np.mean([len(log[i].points) for i in (0, len(log) // 2)]):.0f} points each)",
        ["stage", "runs", "calls", "median ms", "p95 ms", "median / KISS-ICP frame", "median / sensor period"],
        note=f"Baseline, same run: KISS-ICP frame (slam.odometry, deskew + registration) median {kiss_median:.1f} ms; "
        f"sensor period {SENSOR_PERIOD_MS:.0f} ms. Verification: {verification_note}; "
        f"{sum(c.accepted for c in closures)}/{len(closures)} accepted (acceptance runs the stability check; "
        f"rejected: {'; '.join(sorted({c.reason for c in closures if not c.accepted})) or 'none'}). "
        f"kd-tree: the map's {len(prior)} keyframe fingerprints, k={config.reloc.top_k}. MCL: {config.reloc.particles} particles.",
    )
    rows = [
        ("KISS-ICP frame (baseline)", "every frame", kiss.frame_ms),
        (f"representation ({REPRESENTATIONS[fingerprinter.method]})", "every keyframe / reloc frame", images_ms),
        (
            f"fingerprint inference ({LABELS[fingerprinter.method]}, {fingerprinter.dim}-d, 1 scan)",
            "every keyframe / reloc frame",
            inference_ms,
        ),
        ("kd-tree query", "every reloc frame, keyframe", query_ms),
        ("loop verification (per candidate)", "keyframes with candidates", verify_ms),
        ("iSAM2 update", "every keyframe", isam_ms),
        ("iSAM2 update with a loop factor", "accepted loops", isam_loop_ms),
        ("MCL update", "every reloc frame until converged", mcl_ms),
        ("ICP tracking (against the map's submaps)", "every reloc frame once tracking", track_ms),
    ]
    for name, runs, ms in rows:
        if len(ms) == 0:
            stages.add(name, runs, 0, "-", "-", "-", "-")
            continue
        median, p95 = median_p95(ms)
        stages.add(
            name,
            runs,
            len(ms),
            f"{median:.2f}",
            f"{p95:.2f}",
            f"{median / kiss_median:.2f}",
            f"{median / SENSOR_PERIOD_MS:.2f}",
        )

    end_to_end = Section(
        "End to end",
        ["run", "frames", "Hz", "x real time (10 Hz)", "peak RSS MiB", "result"],
        note="Peak RSS: the process's high-water mark during the run alone (reset through /proc/self/clear_refs), "
        "including the Python runtime, torch and open3d already loaded.",
    )
    end_to_end.add("KISS-ICP odometry alone (baseline)", len(log), f"{kiss.hz:.1f}", f"{kiss.hz / 10:.2f}", "-", "-")
    end_to_end.add(
        "locnet-slam map (incl. saving the map)", mapping.frames, f"{mapping.hz:.1f}", f"{mapping.hz / 10:.2f}", f"{map_rss:.0f}",
        f"{len(mapping.keyframes)} keyframes, {mapping.loops_accepted}/{mapping.loops_proposed} loops accepted",
    )  # fmt: skip
    reloc_hz = len(reloc_log) / reloc_seconds
    summary = reloc.summary
    verdict = f"converged at frame {summary['convergence_frame']}" if summary["localized"] else "did not converge"
    end_to_end.add(
        "locnet-slam relocalize (session 1)", len(reloc_log), f"{reloc_hz:.1f}", f"{reloc_hz / 10:.2f}", f"{reloc_rss:.0f}",
        f"{verdict}, tracking share {100 * summary['tracking_share']:.0f} %",
    )  # fmt: skip
    return (
        stages,
        end_to_end,
        {
            "mapping": mapping,
            "kiss": kiss,
            "fingerprints": np.stack(fingerprints),
            "reloc_fingerprints": reloc_fingerprints,
        },
    )


# --- 2. scaling ---------------------------------------------------------------------------------------------


def tiled_fingerprints(real: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """n fingerprints: the real ones tiled, each copy jittered by 10 % of the per-dimension spread
    (exact copies would give a kd-tree degenerate ties)."""
    base = real[rng.integers(0, len(real), n)]
    return (base + rng.normal(0.0, 0.1, base.shape) * real.std(axis=0)).astype(np.float32)


class BruteForce:
    """Baseline: exact search with numpy, squared distances to every fingerprint."""

    def __init__(self, fingerprints: np.ndarray):
        self.fingerprints = fingerprints

    def query(self, query: np.ndarray, k: int) -> np.ndarray:
        squared = np.einsum("ij,ij->i", self.fingerprints - query, self.fingerprints - query)
        nearest = np.argpartition(squared, k)[:k]
        return nearest[np.argsort(squared[nearest])]


class FaissIVF:
    """Approximate: faiss IVF with 4 sqrt(n) lists, 8 probed."""

    def __init__(self, fingerprints: np.ndarray):
        import faiss

        lists = int(4 * np.sqrt(len(fingerprints)))
        self.index = faiss.IndexIVFFlat(faiss.IndexFlatL2(fingerprints.shape[1]), fingerprints.shape[1], lists)
        sample = fingerprints[np.random.default_rng(0).permutation(len(fingerprints))[: 40 * lists]]
        self.index.train(sample)
        self.index.add(fingerprints)
        self.index.nprobe = 8

    def query(self, query: np.ndarray, k: int) -> np.ndarray:
        return self.index.search(query[None], k)[1][0]


def index_backends() -> tuple[dict[str, Callable], str]:
    backends = {
        "numpy brute force (baseline)": BruteForce,
        "scipy cKDTree": FingerprintIndex,
    }
    try:
        import faiss

        faiss.omp_set_num_threads(1)  # single queries: threads only add overhead, and compare like with like
        backends["faiss IndexFlatL2"] = lambda f: FingerprintIndex(f, backend="faiss")
        backends["faiss IVFFlat (nprobe 8)"] = FaissIVF
        return backends, f"faiss {faiss.__version__}, 1 thread"
    except ImportError as exc:
        return backends, f"faiss not installed ({exc}): pip install 'locnet-slam[faiss]'"


def index_mib(index) -> float:
    """Size of the whole index object serialized (its data included): RSS growth misses C++ allocations."""
    return len(pickle.dumps(index, protocol=pickle.HIGHEST_PROTOCOL)) / 2**20


def _nearest(index, query: np.ndarray, k: int) -> np.ndarray:
    if isinstance(index, FingerprintIndex):
        return index.query(query, k)[1]
    return index.query(query, k)


def index_scaling(real: np.ndarray, sizes, queries: np.ndarray, k: int = 3, seed: int = 0) -> Section:
    """Single-query latency, build time, memory (RSS growth) and recall@1 against brute force, per size."""
    backends, note = index_backends()
    rng = np.random.default_rng(seed)
    section = Section(
        f"Fingerprint index scaling ({real.shape[1]}-d, k={k}, single queries)",
        [
            "fingerprints",
            "backend",
            "build s",
            "memory MiB",
            "query median us",
            "query p95 us",
            "query / brute force",
            "recall@1",
        ],
        note=f"{note}. Fingerprints: real LocNet fingerprints of the simulated log, tiled and jittered; memory: the "
        "serialized index (data included; brute force: the float32 array).",
    )
    for n in sizes:
        data = tiled_fingerprints(real, n, rng)
        jittered = tiled_fingerprints(queries, len(queries), rng)
        count = max(20, min(len(jittered), int(2e7 / n)))  # fewer queries for the big, slow baselines
        jittered = jittered[:count]
        exact, brute_median = None, None
        for name, build in backends.items():
            gc.collect()
            started = time.perf_counter()
            index = build(data)
            build_s, memory = time.perf_counter() - started, index_mib(index)
            ms, results = timings_ms(partial(_nearest, index, k=k), list(jittered))
            top1 = np.array([r[0] for r in results])
            exact = top1 if exact is None else exact
            median, p95 = median_p95(1e3 * ms)
            brute_median = median if brute_median is None else brute_median
            section.add(
                f"{n:.0e}", name, f"{build_s:.2f}", f"{memory:.1f}", f"{median:.0f}", f"{p95:.0f}",
                f"{median / brute_median:.2f}", f"{np.mean(top1 == exact):.3f}",
            )  # fmt: skip
            del index
        del data
    return section


def route_scaling(log, lengths, config, fingerprinter, full: MappingResult) -> Section:
    """Mapping time per stage versus route length (prefixes of the same log; the longest run is reused)."""
    results = {}
    for length in lengths[:-1]:
        results[length] = MappingPipeline(SubsetLog(log, np.arange(length)), config, fingerprinter).run()
    results[lengths[-1]] = full
    stages = ["odometry", "submaps", "fingerprints", "loop search", "verification", "graph", "batch optimization"]
    first, last = lengths[0], lengths[-1]
    section = Section(
        "Mapping time versus route length (s; exponent: log(t_last / t_first) / log(L_last / L_first), 1 = linear)",
        ["stage"] + [f"{n} frames" for n in lengths] + ["exponent"],
        note="Same simulated drive, prefixes. The longest run is the end-to-end map run above, made minutes earlier: "
        "on a shared machine the load differs between runs, so compare exponents with the load average in mind. "
        "Loop verification depends on how many candidates the route offers, so it need not scale with length.",
    )
    for stage in stages + ["total"]:
        seconds = [r.seconds if stage == "total" else r.timings.get(stage, 0.0) for r in results.values()]
        exponent = (
            np.log(seconds[-1] / seconds[0]) / np.log(last / first)
            if seconds[0] > 0 and seconds[-1] > 0
            else float("nan")
        )
        section.add(stage, *(f"{s:.2f}" for s in seconds), f"{exponent:.2f}")
    section.add(
        "keyframes / loops proposed", *(f"{len(r.keyframes)} / {r.loops_proposed}" for r in results.values()), ""
    )
    return section


# --- 3. peers -----------------------------------------------------------------------------------------------


def peers_section(log, mapping: MappingResult, kiss: OdometryRun) -> Section:
    section = Section(
        f"Peers on the same simulated drive ({len(log)} frames), ratios to locnet-slam",
        ["system", "loader", "deskew", "ATE RMSE m", "ATE / ours", "loops", "true loops (0.5 m, 2 deg)", "Hz",
         "Hz / ours"],
        note="Fair protocol of slam.benchmarks.harness: every system reads the frames through locnet-slam's loader "
        "with their per-point times and deskews with its own model; each pose is compared with the ground truth at "
        "the instant it refers to (the stamp for locnet-slam, the sweep's last point for the KISS-ICP-based peers). "
        "KISS-ICP baseline: the same library through slam.odometry. MapClosures detects closures only (no "
        "optimization): its ATE is its odometry's.",
    )  # fmt: skip
    ate, _ = trajectory_figures(log.gt_poses, mapping.poses)
    loops = mapping_loops(mapping)
    ours = {"ate": ate, "hz": mapping.hz}

    def add(name, loader, deskew, ate_m, accepted, true, hz):
        section.add(
            name, loader, deskew, f"{ate_m:.2f}", f"{ate_m / ours['ate']:.2f}", "-" if accepted is None else accepted,
            "-" if true is None else true, f"{hz:.1f}", f"{hz / ours['hz']:.2f}",
        )  # fmt: skip

    own = ("locnet-slam's loader", "slam.odometry, per-point times")
    add("locnet-slam (ours)", *own, ate, len(loops), count_true_loops(log.gt_poses, loops), mapping.hz)
    add("KISS-ICP odometry via slam.odometry (baseline)", *own, trajectory_figures(log.gt_poses, kiss.poses)[0],
        None, None, kiss.hz)  # fmt: skip
    for name, runner in PEERS.items():
        peer = runner(log)
        if isinstance(peer, str):
            section.add(name, peer, *[""] * 7)
        else:
            accepted = None if peer.loops is None else len(peer.loops)
            add(name, peer.loader, peer.deskew, trajectory_figures(peer.truth, peer.poses)[0], accepted,
                peer.true_loops, peer.hz)  # fmt: skip
    return section


# --- the recipe ---------------------------------------------------------------------------------------------


def write_report(out: Path, header: str, sections: list[Section]) -> None:
    """Markdown, written to a temporary file renamed into place: a failed run keeps the last report."""
    out.parent.mkdir(parents=True, exist_ok=True)
    text = header + "\n\n" + "\n\n".join(s.markdown() for s in sections) + "\n"
    with tempfile.NamedTemporaryFile("w", dir=out.parent, prefix=f".{out.name}.", delete=False) as handle:
        handle.write(text)
    os.chmod(handle.name, 0o644)  # NamedTemporaryFile creates it private
    os.replace(handle.name, out)


def run(quick: bool = False, out: Path | None = None, console: Console | None = None) -> Path:
    mode = QUICK if quick else FULL
    out = Path(out) if out is not None else OUTPUT / ("bench_quick.md" if quick else "bench.md")
    logs = out.parent / "bench_logs"
    console = console or Console()
    started = time.perf_counter()
    config = load_config()
    fingerprinter = load_fingerprinter(config.map.fingerprint_method, config.map.weights, config)
    console.print(f"[bold]locnet-slam bench ({mode.name})[/]: {load_average()}")
    log = cached_log(logs, mode.route, 0, mode.map_frames, config)
    reloc_log = cached_log(logs, mode.route, 1, mode.reloc_frames, config)
    sections = []
    with tempfile.TemporaryDirectory(prefix="locnet-bench-") as scratch:
        console.print("stages and end-to-end runs ...")
        with frame_loop_threads():  # per-stage timings under the pipelines' thread limits, baseline included
            stages, end_to_end, shared = stage_section(mode, config, fingerprinter, log, reloc_log, Path(scratch))
        sections += [stages, end_to_end]
        console.print(stages.rich(), end_to_end.rich(), f"[dim]{load_average()}[/]")
    console.print("index scaling ...")
    sections.append(
        index_scaling(shared["fingerprints"], mode.index_sizes, shared["reloc_fingerprints"], k=config.reloc.top_k)
    )
    console.print(sections[-1].rich(), f"[dim]{load_average()}[/]")
    console.print("mapping versus route length ...")
    sections.append(route_scaling(log, mode.lengths, config, fingerprinter, shared["mapping"]))
    console.print(sections[-1].rich(), f"[dim]{load_average()}[/]")
    console.print("peers ...")
    sections.append(peers_section(log, shared["mapping"], shared["kiss"]))
    console.print(sections[-1].rich())
    header = (
        f"# locnet-slam bench ({mode.name})\n\nSimulated HDL-64 drive `{mode.route} {mode.map_frames}` (session 0, "
        f"{len(log)} frames) and `{mode.reloc_frames}` (session 1) from {logs}; fingerprints "
        f"{fingerprinter.method}; every pose, at the sensor's 10 Hz. Shared machine: {load_average()} at the end; all figures are wall time under that load. "
        f"Total bench time {time.perf_counter() - started:.0f} s.\n\nCommand: `locnet-slam bench{' --quick' if quick else ''}`"
    )
    write_report(out, header, sections)
    save_config(config, out.parent / f"{out.stem}_config")
    console.print(f"{load_average()}; wrote {out} in {time.perf_counter() - started:.0f} s")
    return out
