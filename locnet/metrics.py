"""Place-recognition metrics over exhaustive pair matching (Sec. IV-B).

Every pair of scans is compared except temporally adjacent scans of the same drive (closer in time than
``exclude_window_s``); a pair is a true match when the two ground-truth positions are within p metres. A pair
is predicted a match when its descriptor distance D_W <= tau; sweeping tau over all distances gives the
precision-recall curve, and F1max is the best F1 on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def candidate_pairs(stamps: np.ndarray, logs: np.ndarray, exclude_window_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Index arrays (i, j), i < j, of the pairs that are compared."""
    i, j = np.triu_indices(len(stamps), k=1)
    keep = (logs[i] != logs[j]) | (np.abs(stamps[i] - stamps[j]) >= exclude_window_s)
    return i[keep], j[keep]


@dataclass
class PRCurve:
    thresholds: np.ndarray  # descriptor distances, ascending
    precision: np.ndarray
    recall: np.ndarray
    positives: int  # pairs within p metres

    @property
    def f1(self) -> np.ndarray:
        return 2 * self.precision * self.recall / np.maximum(self.precision + self.recall, 1e-12)

    @property
    def f1max(self) -> float:
        return float(self.f1.max()) if len(self.f1) else 0.0

    @property
    def best_threshold(self) -> float:
        return float(self.thresholds[np.argmax(self.f1)]) if len(self.f1) else float("nan")


def precision_recall(distances: np.ndarray, is_match: np.ndarray) -> PRCurve:
    """PR curve of the classifier D_W <= tau for every tau among ``distances``."""
    order = np.argsort(distances, kind="stable")
    d, hits = distances[order], is_match[order]
    true_positives = np.cumsum(hits)
    last_of_tie = np.r_[d[1:] != d[:-1], True]  # tied distances are one threshold
    predicted = np.arange(1, len(d) + 1)[last_of_tie]
    tp = true_positives[last_of_tie]
    positives = int(hits.sum())
    return PRCurve(d[last_of_tie], tp / predicted, tp / max(positives, 1), positives)


def pair_curve(
    descriptor_distance: np.ndarray, positions: np.ndarray, i: np.ndarray, j: np.ndarray, p: float
) -> PRCurve:
    """PR curve for the pairs (i, j) given their descriptor distances and the scans' positions."""
    metric = np.linalg.norm(positions[i, :3] - positions[j, :3], axis=1)
    return precision_recall(descriptor_distance, metric <= p)


def euclidean_pair_distances(
    fingerprints: np.ndarray, i: np.ndarray, j: np.ndarray, chunk: int = 1 << 20
) -> np.ndarray:
    fingerprints = np.asarray(fingerprints, dtype=np.float32)
    out = np.empty(len(i), dtype=np.float32)
    for s in range(0, len(i), chunk):  # chunks keep the (pairs, d) difference array small
        out[s : s + chunk] = np.linalg.norm(fingerprints[i[s : s + chunk]] - fingerprints[j[s : s + chunk]], axis=1)
    return out
