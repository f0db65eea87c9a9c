"""The only module that imports rerun. ``make_visualizer("off")`` gives a no-op visualizer.

Spec strings: ``off`` | ``spawn`` | ``save:PATH.rrd`` (or just ``PATH.rrd``) | ``connect`` | ``connect:ADDR``.
"""

from __future__ import annotations

import numpy as np


class Visualizer:
    """No-op base: every stage calls these unconditionally; the rerun subclass draws them."""

    def set_frame(self, index: int, stamp: float) -> None: ...

    def log_scan(self, points_world: np.ndarray, ring: np.ndarray | None = None) -> None: ...

    def log_map_cloud(self, points: np.ndarray) -> None: ...

    def log_trajectory(self, name: str, poses: np.ndarray) -> None: ...

    def log_pose(self, name: str, pose: np.ndarray) -> None: ...

    def log_keyframes(self, poses: np.ndarray) -> None: ...

    def log_loops(self, query_positions: np.ndarray, match_positions: np.ndarray, accepted: np.ndarray) -> None: ...

    def log_particles(self, xy_yaw: np.ndarray, weights: np.ndarray) -> None: ...

    def log_scalar(self, name: str, value: float) -> None: ...

    def close(self) -> None: ...


def make_visualizer(spec: str = "off", app_id: str = "locnet-slam") -> Visualizer:
    if spec in ("", "off", None):
        return Visualizer()
    raise NotImplementedError("rerun visualizer not built yet")
