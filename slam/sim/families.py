"""The simulator's world families, by name.

- ``"town"`` (``slam.sim.world.World``): the **training family**. Every training and tuning run (LocNet weights,
  thresholds, MCL and verification gates, any default chosen on simulated data) uses it; it is the default.
- ``"heldout"`` (``slam.sim.heldout.HeldoutWorld``): built differently (street-side layout, building and
  vegetation shapes, clutter, ground model, object statistics), for evaluation only. It must never be used for
  training or tuning: it is what shows that the learned and tuned parts hold in worlds they never saw.
"""

from __future__ import annotations

import numpy as np

from slam.sim.heldout import HeldoutWorld
from slam.sim.world import StreetWorld, World

WORLD_FAMILIES: dict[str, type[StreetWorld]] = {"town": World, "heldout": HeldoutWorld}


def make_world(family: str, route_poses: np.ndarray, seed: int = 0, session: int = 0,
               repeat: float | None = None) -> StreetWorld:  # fmt: skip
    """The world of ``family`` around ``route_poses`` (see ``StreetWorld``)."""
    if family not in WORLD_FAMILIES:
        raise ValueError(f"unknown world family {family!r}; known: {', '.join(WORLD_FAMILIES)}")
    return WORLD_FAMILIES[family](route_poses, seed, session, repeat=repeat)
