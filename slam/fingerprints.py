"""LocNet on drive logs: locnet's fingerprinters take a scan's arrays, slam's pipelines hand them Frames.

Errors name the frame they came from (``DataError``), like every other bad input the pipelines meet.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from locnet import inference
from locnet.config import RepresentationConfig
from locnet.errors import InputError
from locnet.representation import ring_histograms
from slam.config import MapConfig
from slam.types import DataError, Frame


def frame_representation(frame: Frame, config: RepresentationConfig | None = None) -> np.ndarray:
    """The ring-histogram image of one frame; the frame must carry ring ids (every loader fills them)."""
    try:
        return ring_histograms(frame.points, frame.ring, config)
    except InputError as exc:
        raise DataError(f"{frame.source or 'frame'}: {exc}") from None


class FrameFingerprinter:
    """A locnet fingerprinter called with a Frame; every other attribute (method, dim, weights_sha256,
    suggested_threshold, LocNet's representation and batch_representations) is the wrapped one's."""

    def __init__(self, fingerprinter: inference.Fingerprinter):
        self.fingerprinter = fingerprinter

    def __call__(self, frame: Frame) -> np.ndarray:
        try:
            return self.fingerprinter(frame.points, frame.ring)
        except InputError as exc:
            raise DataError(f"{frame.source or 'frame'}: {exc}") from None

    def __getattr__(self, name: str):
        if name == "fingerprinter":  # not set yet (copy, unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.fingerprinter, name)


def load_fingerprinter(method: str | None = None, weights: Path | str | None = None, config=None) -> FrameFingerprinter:
    """A Frame fingerprinter by method name (None: ``map.fingerprint_method``'s default); ``weights`` None = the
    weights shipped with locnet (the learned methods only); ``config`` (a PipelineConfig) supplies ``train.threads``
    for torch."""
    threads = config.train.threads if config is not None else None
    method = method or MapConfig.model_fields["fingerprint_method"].default
    return FrameFingerprinter(inference.load_fingerprinter(method, weights, threads))
