"""Fingerprinters: a scan's points (and ring ids) -> a fixed-length vector whose Euclidean distance ranks places.

``load_fingerprinter("locnet")`` wraps the trained branch G_W (default: the weights shipped with the package),
``load_fingerprinter("locnet++")`` LocNet++ (ring histograms plus the Scan Context grid, ``locnet.model.LocNetPP``),
``load_fingerprinter("locnet++sc")`` LocNet++ with the grid's azimuth spectrum appended,
``load_fingerprinter("locnet++rerank")`` LocNet++ with the grid itself, re-ranked by Scan Context's column shift;
the handcrafted methods (fast-histogram, scan-context, spin-image, esf) share the same interface.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from importlib.resources import as_file, files
from pathlib import Path

import numpy as np
import torch

from locnet.baselines import scan_context as sc
from locnet.baselines.esf import esf
from locnet.baselines.fast_histogram import fast_histogram
from locnet.baselines.spin_image import spin_image
from locnet.checkpoint import file_sha256, load_checkpoint
from locnet.config import RepresentationConfig
from locnet.errors import InputError
from locnet.index import Rerank
from locnet.metrics import euclidean_pair_distances
from locnet.representation import ring_histograms

# Package data (pyproject.toml), so that every install has them; reproduce with tools/train_weights.sh.
DEFAULT_WEIGHTS = files("locnet") / "weights" / "locnet_weights.pt"
DEFAULT_PP_WEIGHTS = files("locnet") / "weights" / "locnetpp_weights.pt"
METHODS = ("locnet", "locnet++", "locnet++sc", "locnet++rerank", "fast-histogram", "scan-context", "spin-image", "esf")


class Fingerprinter:
    """Base: ``__call__(points, ring) -> (dim,)`` float32 for points (M, 3) and ring ids (M,) (only LocNet reads
    them); ``pair_distances`` serves the evaluation; ``rerank``: how an index of its fingerprints ranks them (None:
    by Euclidean distance)."""

    method: str
    dim: int
    weights_sha256: str | None = None
    suggested_threshold: float | None = None
    rerank: Rerank | None = None

    def __call__(self, points: np.ndarray, ring: np.ndarray | None = None) -> np.ndarray:
        raise NotImplementedError

    def pair_distances(self, descriptors: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        return euclidean_pair_distances(descriptors, i, j)


class LocNetFingerprinter(Fingerprinter):
    method = "locnet"
    network = "locnet"  # the model whose weights it loads

    def __init__(self, weights: Path, threads: int | None = None):
        checkpoint = load_checkpoint(weights)
        if checkpoint.model_config.method != self.network:
            raise InputError(f"{weights}: weights of {checkpoint.model_config.method}, not of {self.network}")
        self.model = checkpoint.build_model()
        self.representation: RepresentationConfig = checkpoint.representation
        self.dim = checkpoint.model_config.fingerprint_dim
        self.weights_sha256 = file_sha256(weights)
        threshold = checkpoint.calibration.get("threshold")
        self.suggested_threshold = None if threshold is None or not np.isfinite(threshold) else float(threshold)
        self.calibration = checkpoint.calibration
        if threads:
            torch.set_num_threads(threads)

    def representation_of(self, points: np.ndarray, ring: np.ndarray | None) -> np.ndarray:
        return ring_histograms(points, ring, self.representation)

    @torch.no_grad()
    def batch_representations(self, images: np.ndarray, chunk: int = 512) -> np.ndarray:
        """(n, N, b) ring-histogram images -> (n, d) fingerprints."""
        images = torch.as_tensor(np.asarray(images, dtype=np.float32))
        if len(images) == 0:
            return np.empty((0, self.dim), np.float32)
        return torch.cat([self.model(part) for part in images.split(chunk)]).numpy()

    def infer(self, representation: np.ndarray) -> np.ndarray:
        """The fingerprint of one scan's ``representation_of``."""
        return self.batch_representations(representation[None])[0]

    def __call__(self, points: np.ndarray, ring: np.ndarray | None = None) -> np.ndarray:
        return self.infer(self.representation_of(points, ring))


class LocNetPPFingerprinter(LocNetFingerprinter):
    """LocNet++: the fingerprint of a scan's ring histograms and Scan Context grid. The grid also gives the yaw
    between two matched scans (``yaw_between``), which the rotation-invariant fingerprint cannot."""

    method = "locnet++"
    network = "locnet++"

    @torch.no_grad()
    def batch_representations(self, images: np.ndarray, polar: np.ndarray, chunk: int = 512) -> np.ndarray:
        """(n, N, b) ring-histogram images and (n, rings, sectors) Scan Context grids -> (n, d) fingerprints."""
        images = torch.as_tensor(np.asarray(images, dtype=np.float32))
        polar = torch.as_tensor(np.asarray(polar, dtype=np.float32))
        if len(images) == 0:
            return np.empty((0, self.dim), np.float32)
        parts = zip(images.split(chunk), polar.split(chunk))
        return torch.cat([self.model(image, grid) for image, grid in parts]).numpy()

    def representation_of(self, points: np.ndarray, ring: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """The network's two inputs: the ring-histogram image and the Scan Context grid (its yaw reference)."""
        return ring_histograms(points, ring, self.representation), sc.scan_context(points)

    @torch.inference_mode()
    def infer(self, representation: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        # One scan straight into the network, without batch_representations' conversions and chunks: at this size
        # the fixed costs per call are a sizeable part of the ~0.6 ms.
        image, polar = (torch.from_numpy(np.asarray(part, dtype=np.float32)[None]) for part in representation)
        return self.model(image, polar)[0].numpy()

    @staticmethod
    def yaw_between(query_polar: np.ndarray, match_polar: np.ndarray) -> float:
        """Yaw (rad) that turns the query scan onto the match (the best column shift of their grids)."""
        return sc.yaw_between(query_polar, match_polar)


class ExtendedLocNetPPFingerprinter(LocNetPPFingerprinter):
    """LocNet++'s fingerprint extended by a function of the scan's Scan Context grid (``fuse``); ``network_dim``:
    the LocNet++ part's length."""

    def __init__(self, weights: Path, threads: int | None = None):
        super().__init__(weights, threads)
        self.network_dim = self.dim

    def fuse(self, fingerprints: np.ndarray, polar: np.ndarray) -> np.ndarray:
        """(n, d) LocNet++ fingerprints and their (n, rings, sectors) grids -> (n, dim) fingerprints."""
        raise NotImplementedError

    def batch_representations(self, images: np.ndarray, polar: np.ndarray, chunk: int = 512) -> np.ndarray:
        if len(images) == 0:
            return np.empty((0, self.dim), np.float32)
        return self.fuse(super().batch_representations(images, polar, chunk), polar)

    def infer(self, representation: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        return self.fuse(super().infer(representation), representation[1])


@dataclass(frozen=True)
class SpectrumFusion:
    """How ``locnet++sc`` weighs LocNet++'s fingerprint against the Scan Context grid's azimuth spectrum: each part
    divided by its median pair distance, then weighted ``weight`` : 1 - ``weight``. Chosen on the training family
    by tools/tune_fusion.py (best mean F1max at p = 3 m over its five KITTI drives); ``threshold``: the fused
    distance at F1max on its KITTI 00 drive."""

    harmonics: int = 8
    weight: float = 0.5
    fingerprint_scale: float = 17.202
    spectrum_scale: float = 1.9722
    threshold: float | None = 0.3621


FUSION = SpectrumFusion()


class LocNetPPSpectrumFingerprinter(ExtendedLocNetPPFingerprinter):
    """LocNet++'s fingerprint with the azimuth spectrum of the scan's Scan Context grid appended (``SpectrumFusion``):
    both rotation invariant, so one Euclidean distance (and so the kd-tree) serves both. On worlds the network never
    saw, the spectrum holds where the learned part falls short (docs/benchmarks.md)."""

    method = "locnet++sc"

    def __init__(self, weights: Path, threads: int | None = None, fusion: SpectrumFusion = FUSION):
        super().__init__(weights, threads)
        self.fusion = fusion
        self.dim += sc.RINGS * fusion.harmonics
        self.suggested_threshold = fusion.threshold

    def fuse(self, fingerprints: np.ndarray, polar: np.ndarray) -> np.ndarray:
        """(n, d) LocNet++ fingerprints and their (n, rings, sectors) grids -> (n, dim) fused fingerprints."""
        f = self.fusion
        spectrum = sc.azimuth_spectrum(polar, f.harmonics)
        parts = [fingerprints * (f.weight / f.fingerprint_scale), spectrum * ((1 - f.weight) / f.spectrum_scale)]
        return np.concatenate(parts, axis=-1).astype(np.float32)


@dataclass(frozen=True)
class ColumnShiftRerank:
    """How ``locnet++rerank`` compares two scans: ``weight`` x LocNet++'s Euclidean distance / ``fingerprint_scale``
    + (1 - ``weight``) x Scan Context's column-shift distance / ``grid_scale``, each scale the part's median pair
    distance. Chosen on the training family by tools/tune_rerank.py (best mean F1max at p = 3 m over its five KITTI
    drives and the VLP-16 sessions); ``threshold``: the distance at F1max on its KITTI 00 drive; ``shortlist``: the
    LocNet++ nearest that an index ranks again."""

    weight: float = 0.3
    fingerprint_scale: float = 17.264
    grid_scale: float = 0.5859
    threshold: float | None = 0.4855
    shortlist: int = 50


COLUMN_SHIFT = ColumnShiftRerank()


class LocNetPPRerankFingerprinter(ExtendedLocNetPPFingerprinter):
    """LocNet++'s fingerprint followed by the scan's Scan Context grid (rings x sectors values). An index searches the
    LocNet++ part and ranks its shortlist again by ``ColumnShiftRerank``'s distance: the grid's column shift keeps
    the azimuthal order of a place, which every rotation-invariant fingerprint gives up (docs/benchmarks.md)."""

    method = "locnet++rerank"

    def __init__(self, weights: Path, threads: int | None = None, column_shift: ColumnShiftRerank = COLUMN_SHIFT):
        super().__init__(weights, threads)
        self.column_shift = column_shift
        self.dim += sc.RINGS * sc.SECTORS
        self.suggested_threshold = column_shift.threshold
        self.rerank = Rerank(self.network_dim, column_shift.shortlist, self.distances_to)

    def fuse(self, fingerprints: np.ndarray, polar: np.ndarray) -> np.ndarray:
        polar = np.asarray(polar, dtype=np.float32)
        return np.concatenate([fingerprints, polar.reshape(*polar.shape[:-2], -1)], axis=-1).astype(np.float32)

    def _blend(self, learned: np.ndarray, shift: np.ndarray) -> np.ndarray:
        c = self.column_shift
        shift = np.maximum(shift, 0.0)  # 1 - cosine: a grid against itself may round below 0
        return (c.weight / c.fingerprint_scale) * learned + ((1 - c.weight) / c.grid_scale) * shift

    def _grids(self, descriptors: np.ndarray) -> np.ndarray:
        return descriptors[..., self.network_dim :].reshape(*descriptors.shape[:-1], sc.RINGS, sc.SECTORS)

    def pair_distances(self, descriptors: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        descriptors = np.asarray(descriptors, dtype=np.float32)
        learned = euclidean_pair_distances(descriptors[:, : self.network_dim], i, j)
        return self._blend(learned, sc.pair_distances(self._grids(descriptors), i, j))

    def distances_to(self, query: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        """The distances of one fingerprint (dim,) to each of (n, dim): ``pair_distances`` of those pairs."""
        query, candidates = np.asarray(query, dtype=np.float32), np.asarray(candidates, dtype=np.float32)
        learned = np.linalg.norm(candidates[:, : self.network_dim] - query[: self.network_dim], axis=1)
        return self._blend(learned, sc.distances_to(self._grids(query), self._grids(candidates)))


class HandcraftedFingerprinter(Fingerprinter):
    def __init__(self, method: str, describe_points: Callable[[np.ndarray], np.ndarray]):
        self.method = method
        self._describe_points = describe_points
        self.dim = int(describe_points(np.zeros((1, 3))).size)

    def __call__(self, points: np.ndarray, ring: np.ndarray | None = None) -> np.ndarray:
        return self._describe_points(points)


class ScanContextFingerprinter(Fingerprinter):
    """Fingerprint = ring key (kd-tree search); the evaluation compares full descriptors by column-shift distance."""

    method = "scan-context"
    dim = sc.RINGS

    def __call__(self, points: np.ndarray, ring: np.ndarray | None = None) -> np.ndarray:
        return sc.ring_key(sc.scan_context(points))

    def pair_distances(self, descriptors: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        return sc.pair_distances(descriptors, i, j)


def load_fingerprinter(
    method: str = "locnet",
    weights: Path | str | None = None,
    threads: int | None = None,
    fusion: SpectrumFusion = FUSION,
    column_shift: ColumnShiftRerank = COLUMN_SHIFT,
) -> Fingerprinter:
    """A fingerprinter by method name; ``weights`` None = the shipped weights (``DEFAULT_WEIGHTS``,
    ``DEFAULT_PP_WEIGHTS``), ``threads`` torch's CPU threads (the learned methods only); ``fusion``: locnet++sc's;
    ``column_shift``: locnet++rerank's."""
    learned = {
        "locnet": (LocNetFingerprinter, DEFAULT_WEIGHTS),
        "locnet++": (LocNetPPFingerprinter, DEFAULT_PP_WEIGHTS),
        "locnet++sc": (partial(LocNetPPSpectrumFingerprinter, fusion=fusion), DEFAULT_PP_WEIGHTS),
        "locnet++rerank": (partial(LocNetPPRerankFingerprinter, column_shift=column_shift), DEFAULT_PP_WEIGHTS),
    }
    if method in learned:
        kind, default = learned[method]
        if weights:
            return kind(Path(weights), threads)
        with as_file(default) as path:  # a real file also where the package is not one (a zip)
            return kind(path, threads)
    if method == "scan-context":
        return ScanContextFingerprinter()
    handcrafted = {"fast-histogram": fast_histogram, "spin-image": spin_image, "esf": esf}
    if method not in handcrafted:
        raise ValueError(f"unknown fingerprint method {method!r}; known: {', '.join(METHODS)}")
    return HandcraftedFingerprinter(method, handcrafted[method])
