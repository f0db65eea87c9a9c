"""Place-recognition evaluation on described scans (Sec. IV-B, IV-C), arrays in, curves out.

Within one drive every pair of scans is compared except those closer in time than ``exclude_window_s``; a pair is
a true match when the scans' positions are within p metres and predicted a match when D_W <= tau (F1max over all
tau). Across two sessions every query is compared with every map scan. Scan Context uses its own column-shift
distance, the other methods the Euclidean distance of their fingerprints. ``slam.paper_evaluation`` runs the
paper's protocol on simulated drives with these.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np

from locnet.baselines import scan_context as sc
from locnet.baselines.esf import esf
from locnet.baselines.fast_histogram import fast_histogram
from locnet.baselines.spin_image import spin_image
from locnet.config import RepresentationConfig
from locnet.inference import Fingerprinter, LocNetFingerprinter, LocNetPPFingerprinter
from locnet.metrics import PRCurve, candidate_pairs, pair_curve

HANDCRAFTED = {"fast-histogram": fast_histogram, "spin-image": spin_image, "esf": esf, "scan-context": sc.scan_context}
LABELS = {"locnet": "LocNet", "locnet++": "LocNet++", "locnet++sc": "LocNet++ + SC spectrum", "locnet++rerank": "LocNet++ re-ranked by SC", "fast-histogram": "Fast Histogram", "scan-context": "Scan Context",
          "spin-image": "Spin Image", "esf": "ESF"}  # fmt: skip


def image_key(representation: RepresentationConfig) -> str:
    """The descriptor column of the ring-histogram images made with ``representation``: LocNet and LocNet++
    weights may each have their own (e.g. rows by beam or by elevation)."""
    settings = json.dumps(representation.model_dump(), sort_keys=True)
    return f"rings-{hashlib.sha1(settings.encode()).hexdigest()[:12]}"


def descriptor_keys(fingerprinter: Fingerprinter, method: str) -> set[str]:
    """The descriptor columns ``fingerprints_of`` reads for the method."""
    if isinstance(fingerprinter, LocNetPPFingerprinter):
        return {image_key(fingerprinter.representation), "scan-context"}
    if isinstance(fingerprinter, LocNetFingerprinter):
        return {image_key(fingerprinter.representation)}
    return {method}


def fingerprints_of(fingerprinter: Fingerprinter, method: str, descriptors: dict) -> np.ndarray:
    """Descriptors the method compares: LocNet runs its network on the cached images of its representation,
    LocNet++ on those and the Scan Context grids; Scan Context keeps the grid."""
    if isinstance(fingerprinter, LocNetPPFingerprinter):
        images = descriptors[image_key(fingerprinter.representation)]
        return fingerprinter.batch_representations(images, descriptors["scan-context"])
    if isinstance(fingerprinter, LocNetFingerprinter):
        return fingerprinter.batch_representations(descriptors[image_key(fingerprinter.representation)])
    return descriptors[method]


def within_drive_curves(fingerprinter: Fingerprinter, method: str, data: dict, distances: list[float],
                        exclude_window_s: float) -> dict[float, PRCurve]:  # fmt: skip
    i, j = candidate_pairs(data["stamps"], np.zeros(len(data["stamps"]), int), exclude_window_s)
    d = fingerprinter.pair_distances(fingerprints_of(fingerprinter, method, data), i, j)
    return {p: pair_curve(d, data["positions"], i, j, p) for p in distances}


def cross_session_distances(fingerprinter, method, map_data, query_data) -> np.ndarray:
    """(queries, map) descriptor distances and (queries, map) metric distances."""
    both = {k: np.concatenate([map_data[k], query_data[k]]) for k in descriptor_keys(fingerprinter, method)}
    descriptors = fingerprints_of(fingerprinter, method, both)
    n_map, n_query = len(map_data["stamps"]), len(query_data["stamps"])
    q, m = np.meshgrid(np.arange(n_query), np.arange(n_map), indexing="ij")
    d = fingerprinter.pair_distances(descriptors, n_map + q.ravel(), m.ravel())
    return d.reshape(n_query, n_map)


def localization_probability(descriptor_d: np.ndarray, map_positions, query_positions, p: float, max_distance=50.0):
    """Share of start scans that are localized within x metres of travel, for x = 0..max_distance."""
    nearest = np.argmin(descriptor_d, axis=1)
    success = np.linalg.norm(map_positions[nearest] - query_positions, axis=1) <= p
    travelled = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(query_positions, axis=0), axis=1))]
    success_at = np.flatnonzero(success)
    starts = np.arange(len(success))
    nxt = np.searchsorted(success_at, starts)  # first localized query at or after each start
    reachable = nxt < len(success_at)
    need = np.full(len(starts), np.inf)
    need[reachable] = travelled[success_at[nxt[reachable]]] - travelled[starts[reachable]]
    x = np.linspace(0.0, max_distance, 101)
    return x, (need[None, :] <= x[:, None]).mean(axis=1), float(success.mean())
