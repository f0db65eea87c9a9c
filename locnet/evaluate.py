"""The paper's place-recognition evaluation (Sec. IV-B, IV-C) on simulated scans along real KITTI trajectories.

Protocol (documented choices):
- Drives: the simulator's worlds around the real KITTI ground-truth trajectories 00/02/05/06/08 (HDL-64,
  session 0, world seed ``eval.seed``), every ``eval.frame_step``-th scan. Training used other worlds.
- Table I/II: exhaustive matching of all scan pairs of one drive except those closer in time than
  ``eval.exclude_window_s``; a pair is a true match when the poses are within p metres; a pair is predicted a
  match when D_W <= tau; F1max over all tau. Scan Context uses its own column-shift distance, the other
  methods the Euclidean distance of their fingerprints.
- YQ21-like column: map = session 0, queries = session 1 of trajectory 00 with ``eval.cross_session_sensor``
  (VLP-16); all query x map pairs are compared (different drives: no time window).
- Fig. 4: map = session 0, queries = session 1 of 00 (HDL-64). A query is localized when its nearest map
  fingerprint lies within ``eval.localization_p`` metres; for every start scan we measure the distance
  travelled until the first localized query, and plot the share of starts localized within x metres.
"""

from __future__ import annotations

import csv
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from locnet.baselines import scan_context as sc
from locnet.baselines.esf import esf
from locnet.baselines.fast_histogram import fast_histogram
from locnet.baselines.spin_image import spin_image
from locnet.config import RepresentationConfig
from locnet.inference import Fingerprinter, LocNetFingerprinter, load_fingerprinter
from locnet.metrics import PRCurve, candidate_pairs, pair_curve
from locnet.representation import frame_representation

HANDCRAFTED = {"fast-histogram": fast_histogram, "spin-image": spin_image, "esf": esf, "scan-context": sc.scan_context}
LABELS = {"locnet": "LocNet", "fast-histogram": "Fast Histogram", "scan-context": "Scan Context",
          "spin-image": "Spin Image", "esf": "ESF"}  # fmt: skip


@dataclass(frozen=True)
class Drive:
    route: str
    sensor: str
    session: int
    seed: int
    step: int

    @property
    def name(self) -> str:
        return f"{self.route}-{self.sensor}-s{self.session}-seed{self.seed}-step{self.step}"


def drive_descriptors(drive: Drive, representation: RepresentationConfig, cache_dir: Path,
                      on_scan: Callable[[int, int], None] | None = None) -> dict:  # fmt: skip
    """Simulate ``drive`` once and cache, per scan, the LocNet image, every baseline descriptor and the pose."""
    from slam.sim.routes import load_route
    from slam.sim.simulate import SIM_VERSION, DriveSimulator

    key = hashlib.sha1(json.dumps([drive.name, SIM_VERSION, representation.model_dump()]).encode()).hexdigest()[:12]
    path = Path(cache_dir) / "eval" / f"{drive.name}-{key}.npz"
    if path.is_file():
        return dict(np.load(path))
    route = load_route(drive.route)
    simulator = DriveSimulator(route.poses, drive.sensor, drive.session, drive.seed, route.stamps)
    indices = np.arange(0, len(route), drive.step)
    columns: dict[str, list] = {"locnet": [], **{m: [] for m in HANDCRAFTED}}
    for k, index in enumerate(indices):
        frame = simulator.scan(int(index))
        columns["locnet"].append(frame_representation(frame, representation))
        for method, describe in HANDCRAFTED.items():
            columns[method].append(describe(frame.points))
        if on_scan:
            on_scan(k + 1, len(indices))
    out = {m: np.stack(v) for m, v in columns.items()}
    out["positions"] = simulator.poses[indices, :3, 3]
    out["stamps"] = simulator.stamps[indices]
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.stem + ".partial.npz")
    np.savez_compressed(partial, **out)
    partial.rename(path)
    return out


def fingerprints_of(fingerprinter: Fingerprinter, method: str, descriptors: dict) -> np.ndarray:
    """Descriptors the method compares: LocNet runs its network on the cached images; Scan Context keeps the grid."""
    if isinstance(fingerprinter, LocNetFingerprinter):
        return fingerprinter.batch_representations(descriptors["locnet"])
    return descriptors[method]


def within_drive_curves(fingerprinter: Fingerprinter, method: str, data: dict, distances: list[float],
                        exclude_window_s: float) -> dict[float, PRCurve]:  # fmt: skip
    i, j = candidate_pairs(data["stamps"], np.zeros(len(data["stamps"]), int), exclude_window_s)
    d = fingerprinter.pair_distances(fingerprints_of(fingerprinter, method, data), i, j)
    return {p: pair_curve(d, data["positions"], i, j, p) for p in distances}


def cross_session_distances(fingerprinter, method, map_data, query_data) -> np.ndarray:
    """(queries, map) descriptor distances and (queries, map) metric distances."""
    both = {k: np.concatenate([map_data[k], query_data[k]]) for k in ("locnet", method) if k in map_data}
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
