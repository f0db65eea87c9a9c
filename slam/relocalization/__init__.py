"""Relocalization in a prior map: MCL with range-only LocNet observations, ICP refinement, tracking.

``relocalizer``: the per-frame state machine (``Relocalizer``, ``FrameState``, the statuses); ``results``: the
per-frame results, their summary and the output folder; ``pipeline``: the loop over a drive log.
"""

from slam.relocalization.mcl import Estimate, ParticleFilter, low_variance_resample
from slam.relocalization.pipeline import RelocalizationPipeline, submap_source
from slam.relocalization.relocalizer import CONVERGED, LOST, SEARCHING, TRACKING, FrameState, Relocalizer
from slam.relocalization.results import RelocResult, summarize, write_results
from slam.relocalization.tracking import MapRegistration, PoseTracker, Registration
from slam.sim.truth import first_pose, ground_truth_in_map_frame

__all__ = [
    "CONVERGED", "LOST", "SEARCHING", "TRACKING", "Estimate", "FrameState", "MapRegistration", "ParticleFilter",
    "PoseTracker", "Registration", "RelocResult", "RelocalizationPipeline", "Relocalizer", "first_pose",
    "ground_truth_in_map_frame", "low_variance_resample", "submap_source", "summarize", "write_results",
]  # fmt: skip
