"""Loop-candidate recall at a fixed verification cost: one fingerprint's top k against a union of two.

Mapping verifies at most ``loops.max_verifications`` candidates per keyframe (ICP is the costly stage), so the
question issue 16 asks is whether k candidates drawn from two fingerprints (the nearest of one, then of the
other, alternating, duplicates skipped) find a revisit more often than the k nearest of one. Measured as mapping
proposes them: every scan is a query against the scans before it that lie more than ``loops.exclude_recent_distance``
metres of travel behind (the keyframes the detector may return), without a distance threshold. A query counts when
such an earlier scan lies within p metres; it is recalled when one of its k candidates does.

The drives are ``locnet-slam evaluate``'s (``slam.paper_evaluation``: simulated scans on the real KITTI
trajectories 00/02/05/06/08, HDL-64, every 5th scan, the descriptor cache). Scan Context ranks with its own
column-shift distance over every earlier scan (its best case; the product searches its ring key); ``locnet++rerank``
as the product ranks it, through a ``FingerprintIndex`` of the earlier scans that re-ranks LocNet++'s shortlist. The
union to use is chosen on the training family (``town``); the held-out family is printed beside it and plays no
part in it.

    .venv/bin/python tools/bench_candidates.py            # table to tools/output/bench_candidates.md
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from locnet.evaluate import LABELS, fingerprints_of
from locnet.index import FingerprintIndex
from locnet.inference import load_fingerprinter
from slam.benchmarks.harness import load_average
from slam.config import load_config
from slam.paper_evaluation import Evaluation

OUTPUT = Path(__file__).resolve().parent / "output"
SINGLE = ("locnet++", "scan-context", "locnet++sc", "locnet++rerank", "locnet")
UNIONS = (("locnet++", "scan-context"), ("locnet", "scan-context"), ("locnet++", "locnet"))
KS = (1, 2, 3, 5)
P = 3.0


def rankings(fingerprinter, method: str, data: dict, eligible: list[np.ndarray]) -> list[np.ndarray]:
    """Per query scan, its eligible earlier scans nearest fingerprint first (at most max(KS))."""
    descriptors = fingerprints_of(fingerprinter, method, data)
    out = []
    for query, earlier in enumerate(eligible):
        if len(earlier) == 0:
            out.append(earlier)
            continue
        if fingerprinter.rerank is not None:
            index = FingerprintIndex(descriptors[earlier], rerank=fingerprinter.rerank)
            out.append(earlier[np.atleast_1d(index.query(descriptors[query], k=max(KS))[1])])
            continue
        d = fingerprinter.pair_distances(descriptors, np.full(len(earlier), query), earlier)
        out.append(earlier[np.argsort(d, kind="stable")[: max(KS)]])
    return out


def union(first: np.ndarray, second: np.ndarray, k: int) -> np.ndarray:
    """k candidates taken alternately from two rankings, nearest first, each scan once."""
    picked: list[int] = []
    for a, b in zip(np.r_[first, [-1] * k][:k], np.r_[second, [-1] * k][:k]):
        for c in (a, b):
            if c >= 0 and c not in picked and len(picked) < k:
                picked.append(int(c))
    return np.array(picked, dtype=int)


def recall(candidates: list[np.ndarray], true_sets: list[set], k: int) -> float:
    counted = [i for i, t in enumerate(true_sets) if t]
    return float(np.mean([bool(true_sets[i] & set(candidates[i][:k].tolist())) for i in counted]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=OUTPUT / "bench_candidates.md")
    args = parser.parse_args()
    started = time.perf_counter()
    config = load_config()
    evaluation = Evaluation(config)
    fingerprinters = {m: load_fingerprinter(m, None, config.train.threads) for m in SINGLE}
    exclude = config.loops.exclude_recent_distance
    sections = []
    for world, family in (("town", "training family (`town`)"), ("heldout", "held-out family (`heldout`)")):
        results: dict[str, dict[str, list[float]]] = {}
        queries = {}
        for sequence in evaluation.eval.sequences:
            data = evaluation.drive(world, f"kitti{sequence}")
            positions = data["positions"]
            travelled = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(positions, axis=0), axis=1))]
            eligible = [np.flatnonzero(travelled[:q] < travelled[q] - exclude) for q in range(len(positions))]
            true_sets = [
                set(e[np.linalg.norm(positions[e] - positions[q], axis=1) <= P].tolist())
                for q, e in enumerate(eligible)
            ]
            queries[sequence] = sum(bool(t) for t in true_sets)
            ranked = {m: rankings(f, m, data, eligible) for m, f in fingerprinters.items()}
            for name, candidates in ranked.items():
                for k in KS:
                    results.setdefault(LABELS[name], {}).setdefault(str(k), []).append(recall(candidates, true_sets, k))
            for a, b in UNIONS:
                label = f"{LABELS[a]} + {LABELS[b]} (alternating)"
                for k in KS:
                    merged = [union(x, y, k) for x, y in zip(ranked[a], ranked[b])]
                    results.setdefault(label, {}).setdefault(str(k), []).append(recall(merged, true_sets, k))
        sequences = evaluation.eval.sequences
        header = "| candidates | k | " + " | ".join(f"{s} ({queries[s]} q)" for s in sequences) + " | mean |"
        lines = [f"## {family}", "", header, "|---|---|" + "---|" * (len(sequences) + 1)]
        for label, by_k in results.items():
            for k, values in by_k.items():
                lines.append(
                    f"| {label} | {k} | " + " | ".join(f"{v:.3f}" for v in values) + f" | {np.mean(values):.3f} |"
                )
        sections.append("\n".join(lines))
    text = "\n\n".join(
        [
            "# Loop-candidate recall at k candidates per query (`tools/bench_candidates.py`)",
            f"Simulated HDL-64 scans on the real KITTI trajectories, every {evaluation.eval.frame_step}th scan, "
            f"p = {P} m, candidates older than {exclude:.0f} m of travel; q: queries with a revisit. "
            f"{time.perf_counter() - started:.0f} s, {load_average()}.",
            *sections,
        ]
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
