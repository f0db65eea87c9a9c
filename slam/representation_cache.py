"""Representation caches of drive logs with ground truth, the input of ``locnet.dataset.TrainingSet``.

A cache (.npz) holds one log's N x b images and Scan Context grids (LocNet++'s second input), ground-truth
positions, stamps and the name of its world (logs of the same world share the ground-truth frame, e.g.
sessions 0 and 1 of one route), so training never re-reads or re-simulates scans. With augmentation
(``AugmentConfig.copies`` > 0) every scan is followed by its augmented copies (``locnet.augment``): same
position and stamp, seeded by the log's path and the scan's index, so a rebuild gives the same set. A cache
also records the frames skipped as bad (``data.on_bad_frame=skip``), so that a run reusing the cache reports
them again and a run in ``error`` mode still refuses them.
"""

from __future__ import annotations

import hashlib
import json
import os
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np

from locnet.augment import augment_scan
from locnet.baselines.scan_context import scan_context
from locnet.config import AugmentConfig, RepresentationConfig
from slam.datasets.base import DriveLog
from slam.datasets.scans import iter_frames, logger
from slam.fingerprints import frame_representation
from slam.sim.truth import read_sim_info
from slam.types import DataError, Frame

DEFAULT_CACHE = Path(os.environ.get("LOCNET_SLAM_CACHE", Path.home() / ".cache" / "locnet-slam"))
CONTENTS = "images+polar"  # part of the key: caches without polar grids are rebuilt


def world_frame(log: DriveLog) -> tuple[str, np.ndarray]:
    """The world a log's ground truth lives in and the world pose of its first scan.

    Simulated logs carry ``sim.json`` (route, seed, world_T_origin) at their root: logs of one route and seed
    share a world (per world family), so their scans become pairs across sessions. Other logs are a world of
    their own.
    """
    path = Path(log.path).resolve()
    info = read_sim_info(path)
    if info is not None:
        world = f"{info['route']}|seed={info['seed']}|world={info.get('world_family', 'town')}"
        return world, np.asarray(info["world_T_origin"], dtype=float)
    return str(path), np.eye(4)


def cache_path(log: DriveLog, indices: np.ndarray, config: RepresentationConfig, cache_dir: Path,
               augment: AugmentConfig | None = None) -> Path:  # fmt: skip
    """Cache file keyed by the log's path and modification time, the frame selection, the representation and the
    augmentation."""
    path = Path(log.path).resolve()
    augmentation = augment.model_dump() if augment is not None and augment.copies else None
    key = json.dumps(
        [str(path), path.stat().st_mtime_ns, indices.tolist(), config.model_dump(), CONTENTS, augmentation]
    )
    return Path(cache_dir) / "representations" / f"{path.name}-{hashlib.sha1(key.encode()).hexdigest()[:16]}.npz"


def cache_representations(
    log: DriveLog,
    config: RepresentationConfig,
    cache_dir: Path = DEFAULT_CACHE,
    indices: np.ndarray | None = None,
    on_frame: Callable[[], None] | None = None,
    on_bad_frame: str = "error",
    on_skip: Callable[[int, DataError], None] | None = None,
    augment: AugmentConfig | None = None,
) -> Path:
    """Compute (or find) the cache of ``log``'s frames at ``indices``; returns the .npz path.

    Bad frames raise their DataError (naming file and frame) or, with ``on_bad_frame='skip'``, are left out
    and passed to ``on_skip(index, error)``, also when the cache already exists (see ``iter_frames``).
    ``augment``: ``copies`` augmented copies of every scan follow it (None or 0 copies: the scans only)."""
    if log.gt_poses is None:
        raise DataError(f"{log.path}: training needs ground-truth poses, this log has none")
    indices = np.arange(len(log)) if indices is None else np.asarray(indices)
    on_skip = on_skip or _log_skip
    out = cache_path(log, indices, config, cache_dir, augment)
    copies = augment.copies if augment is not None else 0
    if out.is_file():
        with np.load(out) as cached:
            recorded = "skipped_frames" in cached.files  # caches written before skips were recorded have none
            skipped = list(zip(cached["skipped_frames"].tolist(), cached["skip_reasons"].tolist())) if recorded else []
        _replay_skips(skipped, on_bad_frame, on_skip)
        return out
    skipped: list[tuple[int, str]] = []

    def skip(index: int, error: DataError) -> None:
        skipped.append((index, str(error)))
        on_skip(index, error)

    kept, images, polar, stamps = [], [], [], []
    for index, frame in iter_frames(log, on_bad_frame, indices, on_skip=skip):
        variants = [frame]
        for copy in range(copies):
            rng = np.random.default_rng([zlib.crc32(str(Path(log.path).resolve()).encode()), int(index), copy])
            points, ring = augment_scan(frame.points, frame.ring, augment, rng)
            variants.append(Frame(points, frame.stamp, ring=ring, source=frame.source))
        for variant in variants:
            kept.append(index)
            images.append(frame_representation(variant, config))
            polar.append(scan_context(variant.points))
            stamps.append(frame.stamp)
        if on_frame:
            on_frame()
    if not kept:
        raise DataError(f"{log.path}: no usable frame to train on ({len(skipped)} skipped)")
    out.parent.mkdir(parents=True, exist_ok=True)
    world, world_T_origin = world_frame(log)
    positions = (world_T_origin @ log.gt_poses[kept])[:, :3, 3]
    partial = out.with_name(out.stem + ".partial.npz")  # a crash never leaves a truncated cache behind
    np.savez_compressed(partial, images=np.array(images, dtype=np.float32), polar=np.array(polar, dtype=np.float32),
                        positions=positions, stamps=np.array(stamps),
                        world=world, source=str(log.path), skipped_frames=np.array([i for i, _ in skipped], dtype=int),
                        skip_reasons=np.array([r for _, r in skipped], dtype=str))  # fmt: skip
    partial.rename(out)
    return out


def _log_skip(index: int, error: DataError) -> None:
    logger.warning("skipping frame %d: %s", index, error)


def _replay_skips(skipped: list[tuple[int, str]], on_bad_frame: str, on_skip) -> None:
    """A cache hit behaves like the read it saves: a recorded bad frame stops an ``error`` run, is re-reported
    in a ``skip`` run."""
    for index, reason in skipped:
        if on_bad_frame != "skip":
            raise DataError(reason)
        on_skip(index, DataError(reason))
