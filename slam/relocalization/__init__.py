"""Relocalization in a prior map: MCL with range-only LocNet observations, ICP refinement, tracking."""

from slam.relocalization.mcl import Estimate, ParticleFilter, low_variance_resample
from slam.relocalization.pipeline import (
    CONVERGED,
    LOST,
    SEARCHING,
    TRACKING,
    FrameState,
    RelocalizationPipeline,
    Relocalizer,
    RelocResult,
    ground_truth_in_map_frame,
    submap_source,
)
from slam.relocalization.tracking import MapRegistration, PoseTracker, Registration

__all__ = [
    "CONVERGED", "LOST", "SEARCHING", "TRACKING", "Estimate", "FrameState", "MapRegistration", "ParticleFilter",
    "PoseTracker", "Registration", "RelocResult", "RelocalizationPipeline", "Relocalizer", "ground_truth_in_map_frame",
    "low_variance_resample", "submap_source",
]  # fmt: skip
