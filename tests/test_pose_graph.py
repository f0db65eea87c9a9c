"""Pose graph: a drifting square closed by a loop, a false loop under robust kernels and dropped by pruning, g2o
round trip."""

import numpy as np
import pytest

from slam.config import GraphConfig
from slam.pose_graph import PoseGraph, load_g2o
from slam.types import LoopClosure, inv, se2_to_se3


def square(side_steps: int = 10, step: float = 2.0) -> np.ndarray:
    """True poses around a square, returning to the start (the last pose revisits the first)."""
    poses, pose = [np.eye(4)], np.eye(4)
    for _ in range(4):
        for s in range(side_steps):
            turn = np.pi / 2 if s == side_steps - 1 else 0.0
            pose = pose @ se2_to_se3(step, 0.0, turn)
            poses.append(pose)
    return np.stack(poses)


def drifted(truth: np.ndarray, yaw_bias: float = np.radians(0.8), scale: float = 1.02) -> np.ndarray:
    """Odometry that accumulates a heading bias and a scale error."""
    out = [truth[0]]
    for a, b in zip(truth[:-1], truth[1:]):
        delta = inv(a) @ b
        delta[:3, 3] *= scale
        out.append(out[-1] @ delta @ se2_to_se3(0, 0, yaw_bias))
    return np.stack(out)


def position_rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((a[:, :3, 3] - b[:, :3, 3]) ** 2, axis=1))))


def build(odometry: np.ndarray, config: GraphConfig) -> PoseGraph:
    graph = PoseGraph(config)
    for pose in odometry:
        graph.add_keyframe(pose)
        graph.update()
    return graph


@pytest.mark.parametrize("optimizer", ["lm", "gnc"])
def test_loop_reduces_drift_and_false_loop_does_not_wreck_it(optimizer):
    truth = square()
    odometry = drifted(truth)
    last = len(truth) - 1
    config = GraphConfig(batch_optimizer=optimizer)

    open_loop = build(odometry, config)
    error_open = position_rmse(open_loop.optimize(), truth)

    closed = build(odometry, config)
    closed.add_loop(last, 0, inv(truth[0]) @ truth[last])  # the revisit: the true relative pose
    closed.update(loop_added=True)
    online_error = position_rmse(closed.poses(), truth)
    error_closed = position_rmse(closed.optimize(), truth)
    assert error_open > 2.0, "the synthetic drift should be substantial"
    assert error_closed < 0.25 * error_open
    assert online_error < 0.5 * error_open, "iSAM2 should already use the loop online"

    # Add a wrong loop between the far corners (claims they coincide, 20 m+ away).
    closed.add_loop(20, 0, np.eye(4))
    closed.update(loop_added=True)
    error_false = position_rmse(closed.optimize(), truth)
    assert error_false < 0.3 * error_open, (
        f"false loop wrecked the graph: {error_false:.2f} m vs open {error_open:.2f} m"
    )


def test_a_loop_the_optimized_map_contradicts_is_dropped_and_marked_rejected(tmp_path):
    truth = square()
    last = len(truth) - 1
    true_loop = (last, 0, inv(truth[0]) @ truth[last])
    false_loop = (20, 0, np.eye(4))  # the far corners, 20 m+ apart, said to coincide

    def mapped(config: GraphConfig, loops) -> tuple[PoseGraph, np.ndarray]:
        graph = build(drifted(truth), config)
        for loop in loops:
            graph.add_loop(*loop)
        return graph, graph.optimize()

    only_true, only_true_poses = mapped(GraphConfig(), [true_loop])
    assert only_true.dropped_loops == []

    graph, poses = mapped(GraphConfig(), [true_loop, false_loop])
    [(number, metres, degrees)] = graph.dropped_loops
    assert number == 1 and metres > 10.0, graph.dropped_loops
    np.testing.assert_allclose(poses, only_true_poses, atol=1e-3)  # as if the false loop had never been added
    closures = [LoopClosure(q, m, 0.0, T, 0.9, 0.1, True, "accepted") for q, m, T in (true_loop, false_loop)]
    graph.reject_dropped(closures)
    assert closures[0].accepted
    assert not closures[1].accepted and closures[1].reason.startswith("inconsistent with the optimized map")
    graph.save_g2o(tmp_path / "graph.g2o")
    assert len(load_g2o(tmp_path / "graph.g2o")[1]) == last + 1  # odometry chain + the true loop

    kept, kept_poses = mapped(GraphConfig(prune_residual_m=None), [true_loop, false_loop])
    assert kept.dropped_loops == []
    assert position_rmse(kept_poses, truth) > position_rmse(poses, truth)


def test_g2o_round_trip(tmp_path):
    truth = square(side_steps=4)
    graph = build(drifted(truth), GraphConfig())
    graph.add_loop(len(truth) - 1, 0, np.eye(4))
    poses = graph.optimize()
    graph.save_g2o(tmp_path / "graph.g2o")

    loaded, edges = load_g2o(tmp_path / "graph.g2o")
    np.testing.assert_allclose(loaded, poses, atol=1e-4)  # g2o keeps 6 significant digits
    assert len(edges) == len(truth) - 1 + 1  # odometry chain + one loop
    loop = [e for e in edges if (e[0], e[1]) == (0, len(truth) - 1)]
    assert len(loop) == 1 and np.allclose(loop[0][2], np.eye(4), atol=1e-4)
