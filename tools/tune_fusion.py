"""Chooses ``locnet.inference.SpectrumFusion`` (the ``locnet++sc`` fingerprint) on the training family only.

The drives are those of ``locnet-slam evaluate`` (``slam.paper_evaluation``: simulated scans on the real KITTI
trajectories 00/02/05/06/08, HDL-64, every 5th scan, its representation cache), in the training world family.
Each part's scale is its median pair distance over those drives' compared pairs; every (harmonics, weight) of the
grid is scored by its mean F1max at p = 3 m over the five drives (the paper's protocol, ``locnet.evaluate``), and
the best one is printed with the fused distance at F1max on 00 (the loop-candidate threshold). The held-out
family is evaluated only for the chosen setting, after the choice, and printed beside it: it plays no part in it.

    .venv/bin/python tools/tune_fusion.py            # table to tools/output/tune_fusion.md
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from locnet.baselines import scan_context as sc
from locnet.evaluate import fingerprints_of, within_drive_curves
from locnet.inference import FUSION, SpectrumFusion, load_fingerprinter
from locnet.metrics import candidate_pairs, euclidean_pair_distances
from slam.config import load_config
from slam.paper_evaluation import Evaluation

OUTPUT = Path(__file__).resolve().parent / "output"
HARMONICS = (4, 8, 16)
WEIGHTS = (0.2, 0.35, 0.5, 0.65, 0.8)
SCALE_PAIRS = 200_000  # pairs per drive whose median distance sets each part's scale


def drives(evaluation: Evaluation, world: str) -> dict[str, dict]:
    return {s: evaluation.drive(world, f"kitti{s}") for s in evaluation.eval.sequences}


def scales(network, data: dict[str, dict], harmonics: int, window: float) -> tuple[float, float]:
    """Median pair distance of LocNet++'s fingerprints and of the spectrum over the drives' compared pairs."""
    rng = np.random.default_rng(0)
    fingerprint, spectrum = [], []
    for d in data.values():
        i, j = candidate_pairs(d["stamps"], np.zeros(len(d["stamps"]), int), window)
        keep = rng.choice(len(i), min(SCALE_PAIRS, len(i)), replace=False)
        i, j = i[keep], j[keep]
        fingerprint.append(euclidean_pair_distances(fingerprints_of(network, "locnet++", d), i, j))
        spectrum.append(euclidean_pair_distances(sc.azimuth_spectrum(d["scan-context"], harmonics), i, j))
    return float(np.median(np.concatenate(fingerprint))), float(np.median(np.concatenate(spectrum)))


def f1max(fingerprinter, data: dict[str, dict], window: float) -> dict[str, tuple[float, float]]:
    """Per drive: F1max at p = 3 m and the distance at it."""
    out = {}
    for sequence, d in data.items():
        curve = within_drive_curves(fingerprinter, fingerprinter.method, d, [3.0], window)[3.0]
        out[sequence] = (curve.f1max, curve.best_threshold)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=OUTPUT / "tune_fusion.md")
    args = parser.parse_args()
    config = load_config()
    evaluation = Evaluation(config)
    window = config.eval.exclude_window_s
    network = load_fingerprinter("locnet++", None, config.train.threads)
    training = drives(evaluation, "town")
    rows, best = [], None
    for harmonics in HARMONICS:
        fingerprint_scale, spectrum_scale = scales(network, training, harmonics, window)
        for weight in WEIGHTS:
            fusion = SpectrumFusion(harmonics, weight, round(fingerprint_scale, 3), round(spectrum_scale, 4))
            scores = f1max(load_fingerprinter("locnet++sc", None, config.train.threads, fusion), training, window)
            mean = float(np.mean([f for f, _ in scores.values()]))
            rows.append(
                f"| {harmonics} | {weight} | " + " | ".join(f"{f:.3f}" for f, _ in scores.values()) + f" | {mean:.3f} |"
            )
            print(rows[-1], flush=True)
            if best is None or mean > best[0]:
                best = (mean, replace(fusion, threshold=round(scores["00"][1], 4)))
    chosen = best[1]
    fused = load_fingerprinter("locnet++sc", None, config.train.threads, chosen)
    held_out = f1max(fused, drives(evaluation, "heldout"), window)
    references = {m: f1max(load_fingerprinter(m, None, config.train.threads), drives(evaluation, "heldout"), window)
                  for m in ("locnet++", "scan-context")}  # fmt: skip
    sequences = " | ".join(f"Seq {s}" for s in config.eval.sequences)
    lines = [
        "# `locnet++sc`: the fusion chosen on the training family",
        "",
        "`tools/tune_fusion.py`: F1max at p = 3 m on the training family's evaluation drives (simulated scans on the "
        "real KITTI trajectories, HDL-64, every 5th scan), per (harmonics, weight); scales are each part's median "
        "pair distance on those drives.",
        "",
        f"| harmonics | weight | {sequences} | mean |",
        "|---|---|" + "---|" * (len(config.eval.sequences) + 1),
        *rows,
        "",
        f"Chosen (best mean on the training family): `{chosen}`; shipped: `{FUSION}`.",
        "",
        "Held-out family (evaluated after the choice, for the chosen setting only), F1max at p = 3 m:",
        "",
        f"| method | {sequences} |",
        "|---|" + "---|" * len(config.eval.sequences),
        "| locnet++sc (chosen) | " + " | ".join(f"{f:.3f}" for f, _ in held_out.values()) + " |",
        *(f"| {m} | " + " | ".join(f"{f:.3f}" for f, _ in r.values()) + " |" for m, r in references.items()),
    ]
    args.out.write_text("\n".join(lines) + "\n")
    print(args.out.read_text())


if __name__ == "__main__":
    main()
