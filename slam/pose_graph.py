"""Keyframe pose graph with GTSAM: iSAM2 online, one batch optimization at the end, g2o io.

Nodes are ``X(i)`` for keyframe ``i``. Factors: a prior on ``X(0)``, odometry ``BetweenFactorPose3``
between consecutive keyframes of one chain (a multi-session map holds one chain per session; a later chain is tied
to the first only by loops), and loop ``BetweenFactorPose3(X(match), X(query), match_T_query)`` under
a robust kernel so that a false loop that slipped through verification is down-weighted, not obeyed. After the
final optimization a loop the optimized map still disagrees with (``prune_residual_m`` / ``prune_residual_deg``)
is dropped, the worst first, and the graph optimized again without it: down-weighted is not gone, and a map
should not keep a loop its other loops contradict.

A second graph holds the same factors with their plain Gaussian models: g2o cannot store robust
kernels, and GNC applies its own robust loss to Gaussian factors.
"""

from __future__ import annotations

from pathlib import Path

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from slam.config import GraphConfig
from slam.types import DataError, LoopClosure, inv, pose_error


def _sigmas(translation: float, rotation_deg: float) -> np.ndarray:
    # GTSAM orders Pose3 tangent vectors as (rotation, translation).
    return np.array([np.radians(rotation_deg)] * 3 + [translation] * 3)


class PoseGraph:
    def __init__(self, config: GraphConfig):
        self.config = config
        self.prior_noise = gtsam.noiseModel.Diagonal.Sigmas(_sigmas(1e-3, 1e-3))
        self.odometry_noise = gtsam.noiseModel.Diagonal.Sigmas(
            _sigmas(config.odometry_sigma_t, config.odometry_sigma_r_deg)
        )
        self.loop_gaussian = gtsam.noiseModel.Diagonal.Sigmas(_sigmas(config.loop_sigma_t, config.loop_sigma_r_deg))
        kernels = {
            "cauchy": gtsam.noiseModel.mEstimator.Cauchy,
            "huber": gtsam.noiseModel.mEstimator.Huber,
        }
        self.loop_noise = (
            self.loop_gaussian
            if config.robust_kernel == "none"
            else gtsam.noiseModel.Robust.Create(
                kernels[config.robust_kernel].Create(config.robust_k), self.loop_gaussian
            )
        )
        self._clear()
        self._loop_numbers: list[int] = []  # each loop's number in the order add_loop was called
        self.dropped_loops: list[tuple[int, float, float]] = []  # (number, m, deg) of the loops pruning dropped

    def _clear(self) -> None:
        self.graph = gtsam.NonlinearFactorGraph()  # what the optimizers see
        self.gaussian_graph = gtsam.NonlinearFactorGraph()  # same factors, Gaussian models (g2o, GNC)
        self.loop_factor_indices: list[int] = []
        self.estimate = gtsam.Values()
        self._isam = gtsam.ISAM2(gtsam.ISAM2Params())
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._odometry_poses: list[np.ndarray] = []
        self._chain_starts: list[bool] = []
        self._loops: list[tuple[int, int, np.ndarray]] = []

    def __len__(self) -> int:
        return len(self._odometry_poses)

    def _add(self, factor, gaussian_factor) -> None:
        self.graph.add(factor)
        self.gaussian_graph.add(gaussian_factor)
        self._new_factors.add(factor)

    def add_keyframe(
        self, odometry_pose: np.ndarray, initial: np.ndarray | None = None, new_chain: bool = False
    ) -> int:
        """Add the next keyframe at its odometry pose; returns its id.

        ``new_chain``: the keyframe starts another session's chain (no odometry factor to the previous keyframe;
        its chain must be tied to the first by loops before the next ``update``). ``initial``: its first estimate
        (default: the previous keyframe's estimate moved by odometry; needed for a new chain; the first keyframe
        starts at its prior)."""
        i = len(self._odometry_poses)
        pose = gtsam.Pose3(odometry_pose)
        if i == 0:
            self._add(*(gtsam.PriorFactorPose3(X(0), pose, self.prior_noise),) * 2)
            initial = pose
        elif new_chain:
            if initial is None:
                raise ValueError("a new chain needs its initial estimate in the map frame")
            initial = gtsam.Pose3(initial)
        else:
            previous = self._odometry_poses[-1]
            delta = gtsam.Pose3(np.linalg.inv(previous) @ odometry_pose)
            self._add(*(gtsam.BetweenFactorPose3(X(i - 1), X(i), delta, self.odometry_noise),) * 2)
            # Start from the latest corrected estimate of the previous keyframe, not raw odometry.
            initial = gtsam.Pose3(self.pose(i - 1) @ delta.matrix() if initial is None else initial)
        self._new_values.insert(X(i), initial)
        self.estimate.insert(X(i), initial)
        self._odometry_poses.append(np.asarray(odometry_pose, dtype=float).copy())
        self._chain_starts.append(new_chain)
        return i

    def add_loop(self, query: int, match: int, match_T_query: np.ndarray) -> None:
        self._loop_numbers.append(len(self._loop_numbers) + len(self.dropped_loops))
        self._loops.append((query, match, np.asarray(match_T_query, dtype=float).copy()))
        self._add_loop_factor(query, match, match_T_query)

    def _add_loop_factor(self, query: int, match: int, match_T_query: np.ndarray) -> None:
        measured = gtsam.Pose3(match_T_query)
        self.loop_factor_indices.append(self.graph.size())
        self._add(
            gtsam.BetweenFactorPose3(X(match), X(query), measured, self.loop_noise),
            gtsam.BetweenFactorPose3(X(match), X(query), measured, self.loop_gaussian),
        )

    def update(self, loop_added: bool = False) -> None:
        """One iSAM2 step with only the factors and values added since the last one."""
        self._isam.update(self._new_factors, self._new_values)
        if loop_added:  # a loop moves many nodes at once: let iSAM2 relinearize further
            self._isam.update()
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self.estimate = self._isam.calculateEstimate()

    def pose(self, i: int) -> np.ndarray:
        return self.estimate.atPose3(X(i)).matrix()

    def poses(self) -> np.ndarray:
        return np.stack([self.pose(i) for i in range(len(self))]) if len(self) else np.zeros((0, 4, 4))

    @property
    def odometry_poses(self) -> np.ndarray:
        return np.stack(self._odometry_poses)

    def optimize(self) -> np.ndarray:
        """Batch optimization over the whole graph from the current estimate, then pruning: while a loop's residual
        exceeds the limits, the worst is dropped (``dropped_loops``) and the graph optimized again. (K,4,4) poses."""
        poses = self._optimize_batch()
        limit_m, limit_deg = self.config.prune_residual_m, self.config.prune_residual_deg
        while limit_m is not None and self._loops:
            residuals = np.array([self._residual(poses, loop) for loop in self._loops])
            excess = np.maximum(residuals[:, 0] / limit_m, residuals[:, 1] / limit_deg)
            worst = int(np.argmax(excess))
            if excess[worst] <= 1.0:
                break
            self.dropped_loops.append((self._loop_numbers.pop(worst), *map(float, residuals[worst])))
            del self._loops[worst]
            self._rebuild()
            poses = self._optimize_batch()
        return poses

    @staticmethod
    def _residual(poses: np.ndarray, loop: tuple[int, int, np.ndarray]) -> tuple[float, float]:
        query, match, match_T_query = loop
        metres, radians = pose_error(match_T_query, inv(poses[match]) @ poses[query])
        return metres, float(np.degrees(radians))

    def replace_odometry(self, odometry_poses: np.ndarray, initial: np.ndarray) -> None:
        """The same keyframes and loops on another odometry chain (a repaired start), from ``initial`` (K,4,4)."""
        self._rebuild(list(odometry_poses), initial)

    def _rebuild(self, odometry: list[np.ndarray] | None = None, initial: np.ndarray | None = None) -> None:
        """The same keyframes and loops (less any dropped), on ``odometry`` (default: the same chain), from
        ``initial`` (default: the current estimate)."""
        odometry = self._odometry_poses if odometry is None else odometry
        initial = self.poses() if initial is None else initial
        chain_starts, loops = self._chain_starts, self._loops
        self._clear()
        for pose, guess, new_chain in zip(odometry, initial, chain_starts):
            self.add_keyframe(pose, initial=guess, new_chain=new_chain)
        for loop in loops:
            self._add_loop_factor(*loop)
        self._loops = loops

    def _optimize_batch(self) -> np.ndarray:
        if self._new_factors.size() or self._new_values.size():
            self.update()
        if self.config.batch_optimizer == "gnc" and self.loop_factor_indices:
            params = gtsam.GncLMParams()
            loops = set(self.loop_factor_indices)
            params.setKnownInliers([i for i in range(self.gaussian_graph.size()) if i not in loops])
            gnc = gtsam.GncLMOptimizer(self.gaussian_graph, self.estimate, params)
            # Same scale as the robust kernel: loops whose whitened residual exceeds robust_k are outliers.
            gnc.setInlierCostThresholds(0.5 * self.config.robust_k**2)
            result = gnc.optimize()
        else:
            result = gtsam.LevenbergMarquardtOptimizer(
                self.graph, self.estimate, gtsam.LevenbergMarquardtParams()
            ).optimize()
        self.estimate = result
        return self.poses()

    def reject_dropped(self, loops: list[LoopClosure]) -> None:
        """Mark the loops pruning dropped as rejected: ``loops``' accepted ones, in the order they were added."""
        accepted = [loop for loop in loops if loop.accepted]
        for number, metres, degrees in self.dropped_loops:
            accepted[number].accepted = False
            accepted[number].reason = f"inconsistent with the optimized map: {metres:.2f} m / {degrees:.1f} deg off"

    def error(self) -> float:
        return float(self.graph.error(self.estimate))

    def save_g2o(self, path: Path) -> None:
        """The graph (Gaussian models; robust kernels are not part of g2o) and the current estimate."""
        gtsam.writeG2o(self.gaussian_graph, self.estimate, str(path))


def load_g2o(path: Path | str) -> tuple[np.ndarray, list[tuple[int, int, np.ndarray]]]:
    """Read a pose graph written by ``save_g2o``: poses (K,4,4) by keyframe id and edges (i, j, i_T_j)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: g2o file not found")
    try:
        graph, values = gtsam.readG2o(str(path), True)
    except RuntimeError as exc:
        raise DataError(f"{path}: unreadable g2o file ({exc})") from None
    ids = sorted(int(k) for k in values.keys())  # g2o stores the symbol index: X(i) comes back as i
    if ids != list(range(len(ids))):
        raise DataError(f"{path}: keyframe ids are not 0..{len(ids) - 1}")
    poses = np.stack([values.atPose3(i).matrix() for i in ids]) if ids else np.zeros((0, 4, 4))
    edges = []
    for index in range(graph.size()):
        factor = graph.at(index)
        if isinstance(factor, gtsam.BetweenFactorPose3):
            a, b = factor.keys()
            edges.append((int(a), int(b), factor.measured().matrix()))
    return poses, edges
