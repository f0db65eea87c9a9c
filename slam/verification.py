"""Geometric verification of a loop candidate between two keyframe submaps.

LocNet fingerprints are rotation invariant, so a candidate says nothing about the relative heading
(a revisit may even drive the other way). Verification therefore:

1. coarse yaw search: the query submap's structure (ground removed) is turned in ``yaw_steps`` steps
   about z; each yaw is scored by the share of its points within ``coarse_radius`` of a match structure
   point (one scipy kd-tree, built once);
2. refines the best ``yaw_hypotheses`` yaws with Open3D ICP (point-to-plane or generalized ICP), first
   both submaps voxelized at ``coarse_radius`` / 2 with correspondences up to ``coarse_radius``, then every
   point up to ``max_correspondence``, and keeps the best fitness;
3. accepts only when every gate passes (the first that fails is the ``reason``):
   - neither submap holds a scan whose deskew missed the registered rotation by more than
     ``max_deskew_error_deg`` (checked before any ICP). At the onset of a sharp turn the constant-velocity
     deskew is wrong and the submap comes out bent. On the training family at 5 Hz (97 accepted loops on seven
     drives) the three loops more than 0.5 m / 2 deg off the truth all had a submap 4.0-4.5 deg off; below
     3.5 deg every loop was within 0.36 m / 1.9 deg;
   - the registration moved the query by at most ``max_loop_offset`` (farther lies outside what a
     search started at zero offset can find reliably; candidates that odometry already places farther
     apart than this plus the drift allowance below are rejected before any ICP);
   - fitness >= ``min_fitness``: share of the query's structure points (its ground plane removed: ground
     overlaps under any wrong offset along the road) with a match point within ``max_correspondence``;
   - inlier RMSE <= ``max_rmse``;
   - odometry consistency: the loop's correction to odometry (the distance between the relative pose
     odometry predicts and the one ICP found) is at most ``max_odometry_disagreement`` times the distance
     travelled since the match, plus ``odometry_slack`` (odometry drift grows with travel; far beyond
     that the match is more likely a look-alike place than drift);
   - odometry heading: the loop may turn the query away from the heading odometry predicts by at most
     ``heading_slack_deg`` plus ``heading_drift_deg_per_m`` per metre travelled. Odometry's heading drifts far
     more slowly than its position, while a row of identical facades also matches a drive the other way
     round: on the held-out family's KITTI 00 two such look-alikes, 10 m and 180 deg off, passed every other gate;
   - stability: ICP restarted from the result shifted by ``stability_shift`` metres (forward, back,
     left, right) and turned by +-``stability_yaw_deg`` must come back to it within
     ``stability_tolerance`` m / ``stability_tolerance_deg``. Fitness and RMSE cannot see a corridor or
     a row of look-alike facades: there ICP stops wherever it starts along the unconstrained direction,
     with a good fitness. These wrong-but-tight loops (0.5-3 m off) are what the simulated revisits
     produced; a well-constrained match has one basin and passes.

Everything that depends on one submap alone (normals, the ground-free structure, its kd-tree, the
coarse-pass cloud) is computed once per submap (``prepare``) and shared by the registration, the
stability restarts and every candidate the submap takes part in.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from slam.config import VerificationConfig
from slam.geometry import cloud_with_normals, point_cloud, voxel_centroids
from slam.types import LoopCandidate, LoopClosure, pose_error, se2_to_se3, transform_points

reg = o3d.pipelines.registration


@dataclass
class PreparedSubmap:
    """One submap ready for verification (``LoopVerifier.prepare``)."""

    cloud: o3d.geometry.PointCloud  # every point, with normals: the ICP source or target
    coarse: o3d.geometry.PointCloud  # ``cloud`` voxelized at coarse_radius / 2, with normals: the wide first ICP passes
    structure: np.ndarray  # (S, 3) the non-ground points: yaw score and fitness
    structure_cloud: o3d.geometry.PointCloud  # the same, for open3d's fitness evaluation (as a query)
    structure_tree: cKDTree  # the same, for the coarse yaw score (as a match)


class LoopVerifier:
    def __init__(self, config: VerificationConfig):
        self.config = config
        if config.icp_method == "gicp":
            self._estimation = reg.TransformationEstimationForGeneralizedICP()
        else:
            self._estimation = reg.TransformationEstimationPointToPlane()

    def normals(self, points: np.ndarray) -> np.ndarray:
        """Unit normals (n, 3) float32 of a submap's points at ``normal_radius``: the mapping pipeline
        estimates them once per keyframe and stores them in the map, where tracking uses them too."""
        return np.asarray(cloud_with_normals(points, self.config.normal_radius).normals, dtype=np.float32)

    def prepare(self, points: np.ndarray, normals: np.ndarray | None = None) -> PreparedSubmap:
        """The per-submap part of verification, to compute once and pass to ``verify`` any number of times;
        ``normals``: the points' unit normals (``normals()``, kept with the keyframe), estimated here when None."""
        c = self.config
        cloud = cloud_with_normals(points, c.normal_radius, normals)
        structure = self.structure(points)
        # The wide first passes need few points, as source and as target (Open3D builds the target's kd-tree
        # on every ICP call); normals of its own, since averaging unoriented normals in a voxel can cancel them.
        coarse = cloud_with_normals(np.asarray(voxel_centroids(cloud, c.coarse_radius / 2).points), c.coarse_radius)
        return PreparedSubmap(
            cloud=cloud,
            coarse=coarse,
            structure=structure,
            structure_cloud=point_cloud(structure),
            structure_tree=cKDTree(structure),
        )

    def _prepared(self, submap: np.ndarray | PreparedSubmap) -> PreparedSubmap:
        return submap if isinstance(submap, PreparedSubmap) else self.prepare(submap)

    def coarse_yaws(self, query: np.ndarray, match: np.ndarray | cKDTree) -> tuple[np.ndarray, np.ndarray]:
        """Yaw hypotheses (radians, best first) and their overlap scores, on structure (non-ground) points;
        ``match``: its structure points or their kd-tree."""
        c = self.config
        rng = np.random.default_rng(0)  # a fixed subsample: verification must be repeatable
        sample = query[rng.choice(len(query), size=min(len(query), c.coarse_samples), replace=False)]
        tree = match if isinstance(match, cKDTree) else cKDTree(match)
        yaws = np.arange(c.yaw_steps) * (2 * np.pi / c.yaw_steps)
        turned = np.concatenate([transform_points(se2_to_se3(0, 0, yaw), sample) for yaw in yaws])
        # One query for every yaw, on every core: the search is the per-candidate cost of this step.
        distances, _ = tree.query(turned, distance_upper_bound=c.coarse_radius, workers=-1)
        scores = np.isfinite(distances).reshape(len(yaws), len(sample)).mean(axis=1)
        order = np.argsort(-scores)
        return yaws[order], scores[order]

    def structure(self, points: np.ndarray) -> np.ndarray:
        """The submap without its ground plane: ground overlaps at any yaw and any offset along the road,
        so it would inflate both the yaw score and the fitness of a wrong alignment."""
        cloud = point_cloud(points)
        o3d.utility.random.seed(0)  # RANSAC: the same submaps must give the same verdict
        plane, inliers = cloud.segment_plane(self.config.ground_threshold, 3, 100)
        if abs(plane[2]) < 0.9:  # no roughly horizontal dominant plane: nothing to remove
            return np.asarray(points, dtype=np.float64)
        keep = np.ones(len(points), bool)
        keep[inliers] = False
        return np.asarray(points, dtype=np.float64)[keep]

    def register(
        self, query: np.ndarray | PreparedSubmap, match: np.ndarray | PreparedSubmap
    ) -> tuple[np.ndarray, float, float, float]:
        """match_T_query, fitness and inlier RMSE (of the query's structure points), and the start yaw."""
        c = self.config
        query, match = self._prepared(query), self._prepared(match)
        source, coarse_source, target, coarse_target = query.cloud, query.coarse, match.cloud, match.coarse
        yaws, _ = self.coarse_yaws(query.structure, match.structure_tree)
        criteria = reg.ICPConvergenceCriteria(relative_fitness=1e-4, relative_rmse=1e-4, max_iteration=c.icp_iterations)
        best = None
        for yaw in yaws[: c.yaw_hypotheses]:
            coarse = reg.registration_icp(
                coarse_source, coarse_target, c.coarse_radius, se2_to_se3(0, 0, yaw), self._estimation, criteria
            )
            # The ICP uses every point (the ground pins height, roll and pitch); the score only structure.
            result = reg.registration_icp(
                source, target, c.max_correspondence, coarse.transformation, self._estimation, criteria
            )
            score = reg.evaluate_registration(
                query.structure_cloud, target, c.max_correspondence, result.transformation
            )
            if best is None or score.fitness > best[1].fitness:
                best = (result, score, yaw)
            if score.fitness >= c.min_fitness:  # hypotheses come best first: a passing one ends the search
                break
        result, score, yaw = best
        return np.array(result.transformation), float(score.fitness), float(score.inlier_rmse), float(yaw)

    def instability(
        self, query: np.ndarray | PreparedSubmap, match: np.ndarray | PreparedSubmap, match_T_query: np.ndarray
    ) -> tuple[float, float]:
        """Largest (metres, degrees) by which ICP restarted from perturbed starts misses ``match_T_query``."""
        c = self.config
        query, match = self._prepared(query), self._prepared(match)
        source, coarse_source, target, coarse_target = query.cloud, query.coarse, match.cloud, match.coarse
        # Twice register()'s iterations, so that a start 1.5 m / 10 deg off can reach the basin; the same
        # convergence test (1e-6 instead gave the same verdicts on 113 simulated KITTI candidates, at 1.25x the cost).
        criteria = reg.ICPConvergenceCriteria(
            relative_fitness=1e-4, relative_rmse=1e-4, max_iteration=2 * c.icp_iterations
        )
        d, turn = c.stability_shift, np.radians(c.stability_yaw_deg)
        # Shifts in the match frame, yaw about the query's own origin.
        starts = [se2_to_se3(x, y, 0) @ match_T_query for x, y in ((d, 0), (-d, 0), (0, d), (0, -d))]
        starts += [match_T_query @ se2_to_se3(0, 0, a) for a in (turn, -turn)]
        worst_t = worst_r = 0.0
        for start in starts:
            # The same two passes as register(): wide first so a shifted start can reach the basin.
            coarse = reg.registration_icp(
                coarse_source, coarse_target, c.coarse_radius, start, self._estimation, criteria
            )
            fine = reg.registration_icp(
                source, target, c.max_correspondence, coarse.transformation, self._estimation, criteria
            )
            t, r = pose_error(match_T_query, np.array(fine.transformation))
            worst_t, worst_r = max(worst_t, t), max(worst_r, float(np.degrees(r)))
            if worst_t > c.stability_tolerance or worst_r > c.stability_tolerance_deg:
                break  # one escape is enough to reject
        return worst_t, worst_r

    def allowed_correction(self, travelled: float) -> float:
        """The largest correction to odometry a loop may make after ``travelled`` metres (the odometry gate; inf
        where no odometry connects the two keyframes: another session not yet placed)."""
        return self.config.max_odometry_disagreement * travelled + self.config.odometry_slack

    def allowed_turn(self, travelled: float) -> float:
        """The largest heading correction (deg) to odometry a loop may make after ``travelled`` metres."""
        return self.config.heading_slack_deg + self.config.heading_drift_deg_per_m * travelled

    @staticmethod
    def correction(predicted_match_T_query: np.ndarray, match_T_query: np.ndarray) -> tuple[float, float]:
        """Distance (m) and angle (deg) between the relative pose odometry predicts and the one registration found."""
        metres, radians = pose_error(predicted_match_T_query, match_T_query)
        return metres, float(np.degrees(radians))

    def verify(
        self,
        candidate: LoopCandidate,
        query_submap: np.ndarray | PreparedSubmap | Callable[[], PreparedSubmap],
        match_submap: np.ndarray | PreparedSubmap | Callable[[], PreparedSubmap],
        odometry_match_T_query: np.ndarray,
        travelled: float,
        deskew_error_deg: float = 0.0,
    ) -> LoopClosure:
        """Register the submaps and apply the gates; ``travelled``: odometry distance from match to query (m; inf
        where no odometry connects them: the odometry gates cannot apply, every other gate does);
        ``deskew_error_deg``: the larger of the two submaps' ``Keyframe.deskew_error_deg``.

        A submap may come as points, prepared (``prepare``), or a callable giving it prepared: called only
        when the cheap odometry gate lets the candidate through to ICP."""
        c = self.config
        allowed = self.allowed_correction(travelled)
        predicted_offset = float(np.linalg.norm(odometry_match_T_query[:3, 3]))
        early = None  # a verdict that needs no ICP
        if c.max_deskew_error_deg is not None and deskew_error_deg > c.max_deskew_error_deg:
            early = (
                f"a submap bent by a sharp turn: deskew {deskew_error_deg:.1f} deg off (> {c.max_deskew_error_deg:g})"
            )
        elif predicted_offset > allowed + c.max_loop_offset:
            # No registration within max_loop_offset could pass the odometry gate.
            early = f"odometry puts the places {predicted_offset:.0f} m apart (> {allowed + c.max_loop_offset:.0f} m)"
        if early is not None:
            return LoopClosure(
                candidate.query,
                candidate.match,
                candidate.fingerprint_distance,
                np.eye(4),
                0.0,
                np.inf,
                False,
                early,
                {"travelled": travelled, "deskew_error_deg": deskew_error_deg},
            )
        query_submap, match_submap = (s() if callable(s) else self._prepared(s) for s in (query_submap, match_submap))
        match_T_query, fitness, rmse, yaw = self.register(query_submap, match_submap)
        correction, turn = self.correction(odometry_match_T_query, match_T_query)
        allowed_turn = self.allowed_turn(travelled)
        offset = float(np.linalg.norm(match_T_query[:3, 3]))
        if offset > c.max_loop_offset:
            reason = f"registration offset {offset:.1f} m > {c.max_loop_offset:.1f} m"
        elif fitness < c.min_fitness:
            reason = f"fitness {fitness:.2f} < {c.min_fitness:.2f}"
        elif rmse > c.max_rmse:
            reason = f"rmse {rmse:.2f} m > {c.max_rmse:.2f} m"
        elif correction > allowed:
            reason = f"correction {correction:.1f} m > {allowed:.1f} m allowed after {travelled:.0f} m of travel"
        elif turn > allowed_turn:
            reason = f"turns {turn:.0f} deg off odometry's heading > {allowed_turn:.0f} deg allowed"
        else:
            reason = "accepted"
        spread = (np.nan, np.nan)
        if reason == "accepted":  # the costly gate last, only for loops that passed all others
            spread = self.instability(query_submap, match_submap, match_T_query)
            if spread[0] > c.stability_tolerance or spread[1] > c.stability_tolerance_deg:
                reason = f"unstable: ICP from perturbed starts ends {spread[0]:.2f} m / {spread[1]:.1f} deg away"
        return LoopClosure(
            query=candidate.query,
            match=candidate.match,
            fingerprint_distance=candidate.fingerprint_distance,
            match_T_query=match_T_query,
            fitness=fitness,
            rmse=rmse,
            accepted=reason == "accepted",
            reason=reason,
            extra={
                "coarse_yaw": yaw,
                "correction": correction,
                "turn_deg": turn,
                "travelled": travelled,
                "instability_m": spread[0],
                "instability_deg": spread[1],
                "deskew_error_deg": deskew_error_deg,
            },
        )
