"""Chooses ``locnet.inference.ColumnShiftRerank`` (the ``locnet++rerank`` fingerprint) on the training family only.

The drives are those of ``locnet-slam evaluate`` (``slam.paper_evaluation``: simulated scans on the real KITTI
trajectories 00/02/05/06/08, HDL-64, every 5th scan, and the VLP-16 sessions 0 -> 1 of 00; its representation
cache), in the training world family. Each part's scale is its median pair distance over the five drives' compared
pairs; every weight of LocNet++'s distance against Scan Context's column-shift distance is scored by its mean
F1max at p = 3 m over the six columns (the paper's protocol, ``locnet.evaluate``), and the best is printed with the
fused distance at F1max on 00 (the loop-candidate threshold). The held-out family is evaluated only for the chosen
setting, after the choice, and printed beside it: it plays no part in it.

    .venv/bin/python tools/tune_rerank.py            # table to tools/output/tune_rerank.md
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from locnet.evaluate import cross_session_distances, fingerprints_of
from locnet.inference import COLUMN_SHIFT, ColumnShiftRerank, load_fingerprinter
from locnet.metrics import candidate_pairs, precision_recall
from slam.config import load_config
from slam.paper_evaluation import Evaluation

OUTPUT = Path(__file__).resolve().parent / "output"
WEIGHTS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
CROSS = "00 vlp16 s0/s1"


def pairs_of(evaluation: Evaluation, world: str, window: float) -> dict[str, tuple[dict, np.ndarray, np.ndarray]]:
    """Per column: the drive's descriptors, the compared pairs (i, j) and whether each is a true match (p = 3 m);
    the cross-session column stacks the map session before the queries."""
    out = {}
    for sequence in evaluation.eval.sequences:
        d = evaluation.drive(world, f"kitti{sequence}")
        i, j = candidate_pairs(d["stamps"], np.zeros(len(d["stamps"]), int), window)
        out[sequence] = (d, i, j)
    map_data, query_data = (evaluation.drive(world, "kitti00", "vlp16", s) for s in (0, 1))
    out[CROSS] = (map_data, query_data)
    return out


def column_distances(fingerprinter, data: dict) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per column: the fingerprinter's pair distances and the truth at p = 3 m."""
    out = {}
    for column, value in data.items():
        if column == CROSS:
            map_data, query_data = value
            d = cross_session_distances(fingerprinter, fingerprinter.method, map_data, query_data).ravel()
            metric = np.linalg.norm(query_data["positions"][:, None, :3] - map_data["positions"][None, :, :3], axis=2)
            out[column] = (d, metric.ravel() <= 3.0)
        else:
            drive, i, j = value
            d = fingerprinter.pair_distances(fingerprints_of(fingerprinter, fingerprinter.method, drive), i, j)
            out[column] = (d, np.linalg.norm(drive["positions"][i, :3] - drive["positions"][j, :3], axis=1) <= 3.0)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=OUTPUT / "tune_rerank.md")
    args = parser.parse_args()
    config = load_config()
    evaluation = Evaluation(config)
    window = config.eval.exclude_window_s
    threads = config.train.threads
    training = pairs_of(evaluation, "town", window)
    # The two parts apart (weight 1: LocNet++ alone, 0: Scan Context alone), then every blend of them.
    learned = column_distances(load_fingerprinter("locnet++", None, threads), training)
    shift = column_distances(load_fingerprinter("scan-context"), training)
    drives = [c for c in training if c != CROSS]
    fingerprint_scale = float(np.median(np.concatenate([learned[c][0] for c in drives])))
    grid_scale = float(np.median(np.concatenate([shift[c][0] for c in drives])))
    rows, best = [], None
    for weight in WEIGHTS:
        scores = {
            c: precision_recall(weight * learned[c][0] / fingerprint_scale + (1 - weight) * shift[c][0] / grid_scale,
                                learned[c][1]).f1max
            for c in training
        }  # fmt: skip
        mean = float(np.mean(list(scores.values())))
        rows.append(f"| {weight} | " + " | ".join(f"{f:.3f}" for f in scores.values()) + f" | {mean:.3f} |")
        print(rows[-1], flush=True)
        if best is None or mean > best[0]:
            best = (mean, weight)
    chosen = ColumnShiftRerank(best[1], round(fingerprint_scale, 3), round(grid_scale, 4))
    # The chosen setting through the product's fingerprinter: its scores on both families and its threshold.
    fused = load_fingerprinter("locnet++rerank", None, threads, column_shift=chosen)
    results = {}
    for world, data in (("town", training), ("heldout", pairs_of(evaluation, "heldout", window))):
        references = {
            m: column_distances(load_fingerprinter(m, None, threads), data) for m in ("locnet++", "scan-context")
        }
        curves = {c: precision_recall(d, truth) for c, (d, truth) in column_distances(fused, data).items()}
        results[world] = {"locnet++rerank (chosen)": {c: curve.f1max for c, curve in curves.items()}}
        for m, r in references.items():
            results[world][m] = {c: precision_recall(d, truth).f1max for c, (d, truth) in r.items()}
        if world == "town":
            chosen = replace(chosen, threshold=round(float(curves["00"].best_threshold), 4))
    columns = " | ".join(c if c == CROSS else f"Seq {c}" for c in training)
    lines = [
        "# `locnet++rerank`: the blend chosen on the training family",
        "",
        "`tools/tune_rerank.py`: F1max at p = 3 m on the training family's evaluation drives (simulated scans on the "
        "real KITTI trajectories, HDL-64, every 5th scan; VLP-16 sessions 0 -> 1 of 00), per weight of LocNet++'s "
        f"distance (scale {fingerprint_scale:.3f}) against Scan Context's column-shift distance (scale "
        f"{grid_scale:.4f}); scales are each part's median pair distance on the five drives.",
        "",
        f"| weight | {columns} | mean |",
        "|---|" + "---|" * (len(training) + 1),
        *rows,
        "",
        f"Chosen (best mean on the training family): `{chosen}`; shipped: `{COLUMN_SHIFT}`.",
    ]
    for world, title in (("town", "Training family"), ("heldout", "Held-out family (evaluated after the choice)")):
        lines += ["", f"{title}, F1max at p = 3 m, through `locnet++rerank`'s own distance:", "",
                  f"| method | {columns} |", "|---|" + "---|" * len(training)]  # fmt: skip
        lines += [f"| {m} | " + " | ".join(f"{f:.3f}" for f in r.values()) + " |" for m, r in results[world].items()]
    args.out.write_text("\n".join(lines) + "\n")
    print(args.out.read_text())


if __name__ == "__main__":
    main()
