"""Fingerprinters: a scan -> a fixed-length vector whose Euclidean distance ranks places.

``load_fingerprinter("locnet")`` wraps the trained branch G_W (default: the shipped data/locnet_weights.pt);
the handcrafted methods (fast-histogram, scan-context, spin-image, esf) share the same interface.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch

from locnet.baselines import scan_context as sc
from locnet.baselines.esf import esf
from locnet.baselines.fast_histogram import fast_histogram
from locnet.baselines.spin_image import spin_image
from locnet.checkpoint import file_sha256, load_checkpoint
from locnet.config import RepresentationConfig
from locnet.metrics import euclidean_pair_distances
from locnet.representation import frame_representation
from slam.types import Frame

DEFAULT_WEIGHTS = Path(__file__).resolve().parents[1] / "data" / "locnet_weights.pt"
METHODS = ("locnet", "fast-histogram", "scan-context", "spin-image", "esf")


class Fingerprinter:
    """Base: ``__call__(frame) -> (dim,)`` float32; ``describe``/``pair_distances`` serve the evaluation."""

    method: str
    dim: int
    weights_sha256: str | None = None
    suggested_threshold: float | None = None

    def __call__(self, frame: Frame) -> np.ndarray:
        raise NotImplementedError

    def batch(self, frames: Sequence[Frame]) -> np.ndarray:
        return np.stack([self(frame) for frame in frames]) if len(frames) else np.empty((0, self.dim), np.float32)

    def describe(self, frame: Frame) -> np.ndarray:
        """The descriptor the method's own full comparison uses (the fingerprint, except for Scan Context)."""
        return self(frame)

    def pair_distances(self, descriptors: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        return euclidean_pair_distances(descriptors, i, j)


class LocNetFingerprinter(Fingerprinter):
    method = "locnet"

    def __init__(self, weights: Path, threads: int | None = None):
        checkpoint = load_checkpoint(weights)
        self.model = checkpoint.build_model()
        self.representation: RepresentationConfig = checkpoint.representation
        self.dim = checkpoint.model_config.fingerprint_dim
        self.weights_sha256 = file_sha256(weights)
        threshold = checkpoint.calibration.get("threshold")
        self.suggested_threshold = None if threshold is None or not np.isfinite(threshold) else float(threshold)
        self.calibration = checkpoint.calibration
        if threads:
            torch.set_num_threads(threads)

    def representation_of(self, frame: Frame) -> np.ndarray:
        return frame_representation(frame, self.representation)

    @torch.no_grad()
    def batch_representations(self, images: np.ndarray, chunk: int = 512) -> np.ndarray:
        """(n, N, b) ring-histogram images -> (n, d) fingerprints."""
        images = torch.as_tensor(np.asarray(images, dtype=np.float32))
        if len(images) == 0:
            return np.empty((0, self.dim), np.float32)
        return torch.cat([self.model(part) for part in images.split(chunk)]).numpy()

    def __call__(self, frame: Frame) -> np.ndarray:
        return self.batch_representations(self.representation_of(frame)[None])[0]

    def batch(self, frames: Sequence[Frame]) -> np.ndarray:
        if not len(frames):
            return np.empty((0, self.dim), np.float32)
        return self.batch_representations(np.stack([self.representation_of(f) for f in frames]))


class HandcraftedFingerprinter(Fingerprinter):
    def __init__(self, method: str, describe_points: Callable[[np.ndarray], np.ndarray]):
        self.method = method
        self._describe_points = describe_points
        self.dim = int(describe_points(np.zeros((1, 3))).size)

    def __call__(self, frame: Frame) -> np.ndarray:
        return self._describe_points(frame.points)


class ScanContextFingerprinter(Fingerprinter):
    """Fingerprint = ring key (kd-tree search); full descriptor + column-shift distance for the evaluation."""

    method = "scan-context"
    dim = sc.RINGS

    def __call__(self, frame: Frame) -> np.ndarray:
        return sc.ring_key(sc.scan_context(frame.points))

    def describe(self, frame: Frame) -> np.ndarray:
        return sc.scan_context(frame.points)

    def pair_distances(self, descriptors: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        return sc.pair_distances(descriptors, i, j)


def load_fingerprinter(method: str = "locnet", weights: Path | str | None = None, config=None) -> Fingerprinter:
    """A fingerprinter by method name; ``weights`` None = the shipped data/locnet_weights.pt (LocNet only).

    ``config`` (a PipelineConfig) supplies ``train.threads`` for torch.
    """
    if method == "locnet":
        threads = config.train.threads if config is not None else None
        return LocNetFingerprinter(Path(weights) if weights else DEFAULT_WEIGHTS, threads)
    if method == "scan-context":
        return ScanContextFingerprinter()
    handcrafted = {"fast-histogram": fast_histogram, "spin-image": spin_image, "esf": esf}
    if method not in handcrafted:
        raise ValueError(f"unknown fingerprint method {method!r}; known: {', '.join(METHODS)}")
    return HandcraftedFingerprinter(method, handcrafted[method])
