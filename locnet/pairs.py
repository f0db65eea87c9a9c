"""Training pairs mined from ground-truth positions (Sec. IV-A: 11000 positives, 28220 negatives on KITTI).

Positives: two scans of the same world within ``positive_radius`` metres, from the same drive or from two
sessions (cross-session pairs teach the network what changes between drives). Temporally adjacent scans of one
drive are kept as positives: they are the place seen from a slightly different position, exactly what a revisit
looks like to a rotation-invariant representation, and dropping them left too few positives on short drives.
Negatives: scans farther apart than ``negative_radius`` in the same world, or from different worlds.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from locnet.config import TrainConfig


def mine_pairs(positions: np.ndarray, worlds: np.ndarray, config: TrainConfig, rng: np.random.Generator) -> np.ndarray:
    """(m, 3) int64 rows (i, j, label): label 1 for a positive pair, 0 for a negative one."""
    positions = np.asarray(positions, dtype=float)
    worlds = np.asarray(worlds)
    positives = []
    for world in np.unique(worlds):
        members = np.flatnonzero(worlds == world)
        close = cKDTree(positions[members, :2]).query_pairs(config.positive_radius, output_type="ndarray")
        positives.append(members[close])
    positives = np.concatenate(positives) if positives else np.empty((0, 2), dtype=np.int64)
    if len(positives) > config.max_positives:
        positives = positives[rng.choice(len(positives), config.max_positives, replace=False)]
    if len(positives) == 0:
        raise ValueError("no positive pairs: the drives never come within positive_radius of an earlier scan")

    wanted = int(round(config.negatives_per_positive * len(positives)))
    negatives = np.empty((0, 2), dtype=np.int64)
    for _ in range(20):  # rejection sampling; far pairs are the vast majority, so this ends in one or two rounds
        draw = rng.integers(0, len(positions), size=(2 * wanted, 2))
        far = np.linalg.norm(positions[draw[:, 0], :2] - positions[draw[:, 1], :2], axis=1) > config.negative_radius
        negatives = np.concatenate([negatives, draw[far | (worlds[draw[:, 0]] != worlds[draw[:, 1]])]])
        if len(negatives) >= wanted:
            break
    negatives = negatives[:wanted]
    labelled = [np.column_stack([positives, np.ones(len(positives), int)]),
                np.column_stack([negatives, np.zeros(len(negatives), int)])]  # fmt: skip
    pairs = np.concatenate(labelled).astype(np.int64)
    return pairs[rng.permutation(len(pairs))]
