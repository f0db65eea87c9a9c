"""Per-scan cost of the learned fingerprints (representation + inference, one scan) against a KISS-ICP frame.

The same stages and baseline as ``locnet-slam bench`` (``slam.benchmarks.stages``: the quick mode's simulated
town log, KISS-ICP odometry alone as the pipelines run it, one BLAS and one torch thread), for LocNet and
LocNet++ in one run, so the ratios compare under the same load; for ``locnet++rerank`` also one query of an index of
the log's fingerprints (LocNet++'s shortlist, re-ranked by the blended distance), as loop detection and
relocalization ask it.
Usage: .venv/bin/python tools/bench_fingerprints.py [--frames 0:120] [--out tools/output/bench_fingerprints.md]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from locnet.evaluate import LABELS
from locnet.index import FingerprintIndex
from slam.benchmarks.harness import load_average, odometry_only
from slam.benchmarks.stages import OUTPUT, QUICK, cached_log, median_p95, timings_ms
from slam.config import load_config
from slam.fingerprints import load_fingerprinter
from slam.threads import frame_loop_threads


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", default="0:120")
    parser.add_argument("--out", type=Path, default=OUTPUT / "bench_fingerprints.md")
    args = parser.parse_args()
    config = load_config()
    log = cached_log(OUTPUT / "bench_logs", QUICK.route, 0, args.frames, config)
    frames = [log[i] for i in range(len(log))]
    kiss, _ = median_p95(odometry_only(frames, config).frame_ms)
    rows = [f"| KISS-ICP frame (baseline) | {kiss:.1f} | - | - | 1.00 |"]
    for method in ("locnet", "locnet++", "locnet++sc", "locnet++rerank"):
        fingerprinter = load_fingerprinter(method, None, config)
        with frame_loop_threads():
            represent_ms, inputs = timings_ms(lambda f: fingerprinter.representation_of(f.points, f.ring), frames)
            infer_ms, fingerprints = timings_ms(fingerprinter.infer, [(x,) for x in inputs])
            if fingerprinter.rerank is not None:
                index = FingerprintIndex(
                    np.stack(fingerprints), config.loops.index_backend, rerank=fingerprinter.rerank
                )
                query_ms, _ = timings_ms(lambda f: index.query(f, k=config.loops.top_k), [(f,) for f in fingerprints])
        total = np.median(represent_ms + infer_ms)
        rows.append(f"| {LABELS[method]} ({fingerprinter.dim}-d) | {np.median(represent_ms):.2f} | "
                    f"{np.median(infer_ms):.2f} | {total:.2f} | {total / kiss:.3f} |")  # fmt: skip
        if fingerprinter.rerank is not None:
            shortlist = min(fingerprinter.rerank.shortlist, len(frames))
            rows.append(f"| {LABELS[method]}: one index query, top {config.loops.top_k} of a shortlist of {shortlist} "
                        f"from {len(frames)} | - | - | {np.median(query_ms):.2f} | {np.median(query_ms) / kiss:.3f} |")  # fmt: skip
    text = (
        f"# Learned fingerprints, per-scan cost\n\n`{QUICK.route} {args.frames}` (HDL-64, session 0, {len(frames)} "
        f"frames), one thread each; {load_average()} at the end.\n\nCommand: `.venv/bin/python "
        f"tools/bench_fingerprints.py --frames {args.frames}`\n\n"
        "| stage | representation median ms | inference median ms | total median ms | total / KISS-ICP frame |\n"
        "|---|---|---|---|---|\n" + "\n".join(rows) + "\n"
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
