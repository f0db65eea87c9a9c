"""Map quality without ground truth: what a user with a real log can check in the map they got.

Two measures after the final optimization, and the stretches they point at:

- **Loop residuals**: per accepted loop, how far the optimized relative pose of its two keyframes is from the one
  its registration measured. A loop the graph could not honour (a false loop down-weighted by the robust kernel,
  or one fighting other loops) shows here.
- **Revisit consistency**: keyframes that lie close together in the optimized map but far apart along the drive
  (a revisit) must see the same walls in the same place. The later keyframe's structure points (normals not
  vertical: ground and roofs cannot show a horizontal error) are placed in the earlier keyframe's submap by the
  optimized poses and matched to its nearest point; the residual is the point-to-plane distance along that
  point's normal. A pair's residual is the RMS over the points matched within ``max_distance``; the map's
  consistency score is the mean over its pairs (metres, lower is better).

A keyframe whose revisit residual or loop residual exceeds the configured limit is flagged; flagged keyframes
close together along the drive form one stretch to look at. The cost is bounded: one pair per keyframe at most,
``max_pairs`` in all, query points voxelized at ``voxel``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from slam.config import QualityConfig
from slam.geometry import voxel_centroids
from slam.types import LoopClosure, inv, pose_error, transform_points


@dataclass(frozen=True)
class LoopResidual:
    query: int  # keyframe ids
    match: int
    translation_m: float  # optimized relative pose vs the loop's measured one
    rotation_deg: float


@dataclass(frozen=True)
class RevisitResidual:
    query: int  # the later keyframe
    match: int  # the earlier keyframe it revisits
    distance_m: float  # between the two in the optimized map
    residual_m: float  # RMS point-to-plane distance of the matched structure points (NaN: none matched)
    matched_share: float  # share of the query's structure points with a match point within max_distance


@dataclass(frozen=True)
class FlaggedStretch:
    first_keyframe: int
    last_keyframe: int
    first_frame: int  # input frame indices
    last_frame: int
    reasons: tuple[str, ...]


@dataclass
class MapQuality:
    loops: list[LoopResidual]
    revisits: list[RevisitResidual]
    flagged: list[FlaggedStretch]
    seconds: float
    revisit_candidates: int = 0  # revisit pairs found before the max_pairs bound
    thresholds: dict[str, float] = field(default_factory=dict)

    @property
    def consistency_m(self) -> float:
        """The map-consistency score: mean revisit residual (m, lower is better; NaN: no revisit scored)."""
        residuals = [r.residual_m for r in self.revisits if np.isfinite(r.residual_m)]
        return float(np.mean(residuals)) if residuals else float("nan")

    def headline(self) -> str:
        """One line for summary tables."""
        flagged = f"{len(self.flagged)} flagged stretches"
        if not np.isfinite(self.consistency_m):
            return f"no revisit to score (a drive that never returns), {flagged}"
        return f"consistency {self.consistency_m:.3f} m over {len(self.revisits)} revisit pairs, {flagged}"

    def summary(self) -> dict:
        """The manifest's ``quality`` section (docs/map-format.md)."""
        residuals = np.array([r.residual_m for r in self.revisits if np.isfinite(r.residual_m)])
        loop_t = np.array([r.translation_m for r in self.loops])
        loop_r = np.array([r.rotation_deg for r in self.loops])
        return {
            "consistency_m": _statistic(residuals, np.mean),
            "revisit_pairs": len(self.revisits),
            "revisit_candidates": self.revisit_candidates,
            "revisit_residual_median_m": _statistic(residuals, np.median),
            "revisit_residual_max_m": _statistic(residuals, np.max),
            "revisit_matched_share": _statistic(np.array([r.matched_share for r in self.revisits]), np.mean),
            "loops": len(self.loops),
            "loop_residual_median_m": _statistic(loop_t, np.median),
            "loop_residual_max_m": _statistic(loop_t, np.max),
            "loop_residual_max_deg": _statistic(loop_r, np.max),
            "flagged_stretches": [
                {
                    "keyframes": [s.first_keyframe, s.last_keyframe],
                    "frames": [s.first_frame, s.last_frame],
                    "reasons": list(s.reasons),
                }
                for s in self.flagged
            ],
            "thresholds": self.thresholds,
            "seconds": round(self.seconds, 3),
        }


def _statistic(values: np.ndarray, reduce) -> float | None:
    return round(float(reduce(values)), 4) if len(values) else None


def loop_residuals(poses: np.ndarray, loops: Sequence[LoopClosure]) -> list[LoopResidual]:
    """Per accepted loop: its measured match_T_query against the one the poses (K,4,4) give."""
    out = []
    for loop in (loop for loop in loops if loop.accepted):
        t, r = pose_error(loop.match_T_query, inv(poses[loop.match]) @ poses[loop.query])
        out.append(LoopResidual(loop.query, loop.match, t, float(np.degrees(r))))
    return out


def revisit_pairs(poses: np.ndarray, config: QualityConfig) -> tuple[list[tuple[int, int]], int]:
    """(query, match) keyframe pairs within ``pair_radius`` in the map and ``min_separation`` apart along it: for
    each keyframe its nearest earlier revisited one, at most ``max_pairs`` of them spread evenly along the drive;
    and how many there were before that bound."""
    positions = poses[:, :3, 3]
    travel = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(positions, axis=0), axis=1))])
    nearest: dict[int, tuple[float, int]] = {}
    for a, b in cKDTree(positions).query_pairs(config.pair_radius, output_type="ndarray"):
        match, query = int(min(a, b)), int(max(a, b))
        if travel[query] - travel[match] < config.min_separation:
            continue
        distance = float(np.linalg.norm(positions[query] - positions[match]))
        if query not in nearest or distance < nearest[query][0]:
            nearest[query] = (distance, match)
    pairs = [(query, nearest[query][1]) for query in sorted(nearest)]
    if len(pairs) > config.max_pairs:
        pairs = [pairs[i] for i in np.linspace(0, len(pairs) - 1, config.max_pairs).round().astype(int)]
    return pairs, len(nearest)


class _Submaps:
    """Per keyframe, computed once however many pairs it is in: the voxelized structure points (as a query) and
    the kd-tree and normals of its submap (as a match)."""

    def __init__(self, submaps: Sequence[np.ndarray], normals: Sequence[np.ndarray], config: QualityConfig):
        self.submaps, self.normals, self.config = submaps, normals, config
        self._structure: dict[int, np.ndarray] = {}
        self._trees: dict[int, cKDTree] = {}

    def structure(self, i: int) -> np.ndarray:
        if i not in self._structure:
            vertical = np.abs(np.asarray(self.normals[i], dtype=np.float64)[:, 2]) > self.config.max_normal_z
            points = np.asarray(self.submaps[i], dtype=np.float64)[~vertical]
            self._structure[i] = (
                np.asarray(voxel_centroids(points, self.config.voxel).points) if len(points) else points
            )
        return self._structure[i]

    def tree(self, i: int) -> cKDTree:
        if i not in self._trees:
            self._trees[i] = cKDTree(np.asarray(self.submaps[i], dtype=np.float64))
        return self._trees[i]


def revisit_residual(
    submaps: _Submaps, poses: np.ndarray, query: int, match: int, max_distance: float
) -> RevisitResidual:
    points = submaps.structure(query)
    distance_m = float(np.linalg.norm(poses[query][:3, 3] - poses[match][:3, 3]))
    if not len(points):
        return RevisitResidual(query, match, distance_m, float("nan"), 0.0)
    placed = transform_points(inv(poses[match]) @ poses[query], points)
    distances, nearest = submaps.tree(match).query(placed, distance_upper_bound=max_distance)
    matched = np.isfinite(distances)
    if not matched.any():
        return RevisitResidual(query, match, distance_m, float("nan"), 0.0)
    normals = np.asarray(submaps.normals[match][nearest[matched]], dtype=np.float64)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)  # stored as float16
    target = np.asarray(submaps.submaps[match][nearest[matched]], dtype=np.float64)
    along = np.einsum("ij,ij->i", placed[matched] - target, normals)
    return RevisitResidual(query, match, distance_m, float(np.sqrt(np.mean(along**2))), float(matched.mean()))


def assess_map(
    poses: np.ndarray,
    submaps: Sequence[np.ndarray],
    normals: Sequence[np.ndarray],
    loops: Sequence[LoopClosure],
    frames: np.ndarray,
    config: QualityConfig,
) -> MapQuality:
    """Loop residuals, revisit residuals and flagged stretches of a map: optimized keyframe poses (K,4,4), their
    submaps and unit normals (own frame), the verified loops, and each keyframe's input frame index (K,)."""
    started = time.perf_counter()
    poses = np.asarray(poses, dtype=np.float64)
    loop_res = loop_residuals(poses, loops)
    pairs, candidates = revisit_pairs(poses, config)
    prepared = _Submaps(submaps, normals, config)
    revisits = [revisit_residual(prepared, poses, q, m, config.max_distance) for q, m in pairs]

    reasons: dict[int, list[str]] = {}
    for r in revisits:
        if r.residual_m > config.max_revisit_residual:
            reasons.setdefault(r.query, []).append(
                f"revisit of keyframe {r.match}: point-to-plane {r.residual_m:.2f} m > {config.max_revisit_residual} m"
            )
    for r in loop_res:
        if r.translation_m > config.max_loop_residual or r.rotation_deg > config.max_loop_residual_deg:
            reasons.setdefault(r.query, []).append(
                f"loop to keyframe {r.match}: residual {r.translation_m:.2f} m / {r.rotation_deg:.1f} deg"
            )
    return MapQuality(
        loops=loop_res,
        revisits=revisits,
        flagged=_stretches(reasons, np.asarray(frames), config.stretch_gap),
        seconds=time.perf_counter() - started,
        revisit_candidates=candidates,
        thresholds={
            "max_revisit_residual_m": config.max_revisit_residual,
            "max_loop_residual_m": config.max_loop_residual,
            "max_loop_residual_deg": config.max_loop_residual_deg,
        },
    )


def _stretches(reasons: dict[int, list[str]], frames: np.ndarray, gap: int) -> list[FlaggedStretch]:
    """Flagged keyframes at most ``gap`` keyframe ids apart, grouped into stretches."""
    stretches: list[list[int]] = []
    for keyframe in sorted(reasons):
        if stretches and keyframe - stretches[-1][-1] <= gap:
            stretches[-1].append(keyframe)
        else:
            stretches.append([keyframe])
    return [
        FlaggedStretch(
            int(s[0]), int(s[-1]), int(frames[s[0]]), int(frames[s[-1]]), tuple(x for k in s for x in reasons[k])
        )
        for s in stretches
    ]
