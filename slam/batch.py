"""A fleet's drive logs mapped on Dask, then joined into one map.

``map_session`` is the task, one per log: what ``locnet-slam map LOG`` does for it (odometry, keyframes,
fingerprints, loops within the log, that log's own optimization), held in memory (``SessionMap``) instead of
written. ``BatchMapping`` hands the tasks to a Dask scheduler: ``"synchronous"`` (in this process, one after the
other) or a ``distributed.Client`` (of a ``LocalCluster``, or of a cluster's scheduler, whose workers have
locnet-slam installed and read the logs at the same paths). Then the sessions join in the order of the logs
(``slam.multisession.join_maps``): the first log is session 0, each later one is placed in the map of those before
it by verified inter-session loops, and the graph of every session is optimized once.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import dask
import numpy as np

from slam.config import PipelineConfig
from slam.map_io import Session, frame_poses_from_keyframes, session_info
from slam.multisession import JoinedMap, MapGraph, MapPart, join_maps, save_joined_map
from slam.types import Fingerprinter, Keyframe

COMMAND = "locnet-slam map-batch"


@dataclass
class SessionMap:
    """One log's single-session map in memory: what a task sends back."""

    log: str
    graph: MapGraph  # its keyframes' odometry and optimized poses, every verified loop
    keyframes: list[Keyframe]  # optimized poses
    session: Session  # its manifest entry, one optimized pose per input frame
    metrics: dict[str, float]  # ATE / drift when the log has ground truth
    seconds: float

    def part(self) -> MapPart:
        """The session as a part to join."""
        frames = np.array([kf.frame_index for kf in self.keyframes])

        def sessions(poses: np.ndarray) -> list[Session]:
            moved = frame_poses_from_keyframes(self.session.poses, frames, self.graph.poses, poses, map_frame=True)
            return [Session(self.session.info, moved, self.session.stamps)]

        return MapPart(
            self.log, self.graph, np.stack([kf.fingerprint for kf in self.keyframes]), self.keyframes.__getitem__,
            lambda i: (self.keyframes[i].submap, self.keyframes[i].normals), sessions,
            np.array([kf.deskew_error_deg for kf in self.keyframes]),
        )  # fmt: skip


def map_session(log_path: str, config: PipelineConfig) -> SessionMap:
    """Map one log as ``locnet-slam map`` does (the task run on a Dask worker: it opens the log and loads the
    fingerprinter there)."""
    from slam.datasets import open_drive_log
    from slam.fingerprints import load_fingerprinter
    from slam.mapping import MappingPipeline

    fingerprinter = load_fingerprinter(config.map.fingerprint_method, config.map.weights, config)
    pipeline = MappingPipeline(open_drive_log(Path(log_path), config.data), config, fingerprinter,
                               creation={"command": COMMAND})  # fmt: skip
    result = pipeline.run()
    graph = MapGraph(
        np.zeros(len(result.keyframes), np.int64), pipeline.mapper.graph.odometry_poses,
        np.stack([kf.pose for kf in result.keyframes]), result.loops,
    )  # fmt: skip
    info = session_info(pipeline.creation_info(result))
    return SessionMap(log_path, graph, result.keyframes, Session(info, result.poses, result.stamps), result.metrics,
                      result.seconds)  # fmt: skip


def map_sessions(logs: list[Path], config: PipelineConfig, scheduler="synchronous") -> list[SessionMap]:
    """Each log mapped by one Dask task on ``scheduler`` (a name dask.compute knows, or a ``distributed.Client``)."""
    tasks = [
        dask.delayed(map_session, pure=False)(str(log), config, dask_key_name=f"map-session-{k}")
        for k, log in enumerate(logs)
    ]
    return list(dask.compute(*tasks, scheduler=scheduler))


def local_workers(logs: int, workers: int | None = None) -> tuple[int, int]:
    """Worker processes for a local cluster (default: one per log, at most one per core) and the KISS-ICP threads of
    each, so that together they use each core once."""
    cores = os.cpu_count() or 1
    workers = workers or max(1, min(logs, cores))
    return workers, max(1, cores // workers)


@dataclass
class BatchResult:
    sessions: list[SessionMap]  # each log's own map, in the order of the logs
    joined: JoinedMap
    seconds: dict[str, float]  # wall time of the per-log tasks, the join and the save
    map_path: Path | None = None


class BatchMapping:
    """``run()``: every log mapped by a task on ``scheduler``, the sessions joined into one map, the joint graph
    optimized once, and the map written to ``out`` (None: not saved) atomically."""

    def __init__(
        self, logs: list[Path], config: PipelineConfig, fingerprinter: Fingerprinter, scheduler="synchronous",
        out: Path | None = None, overwrite: bool = False, creation: dict | None = None,
    ):  # fmt: skip
        if not logs:
            raise ValueError("no drive logs to map")
        self.logs = logs
        self.config = config
        self.fingerprinter = fingerprinter
        self.scheduler = scheduler
        self.out = out
        self.overwrite = overwrite
        self.creation = {"command": COMMAND, "batch_logs": [str(log) for log in logs], **(creation or {})}

    def run(self) -> BatchResult:
        seconds = {}
        started = time.perf_counter()
        sessions = map_sessions(self.logs, self.config, self.scheduler)
        seconds["per-log tasks"] = time.perf_counter() - started
        started = time.perf_counter()
        joined = join_maps([s.part() for s in sessions], self.config, self.fingerprinter)
        seconds["join and optimization"] = time.perf_counter() - started
        result = BatchResult(sessions, joined, seconds)
        if self.out is not None:
            started = time.perf_counter()
            result.map_path = save_joined_map(
                self.out, joined, self.config, self.fingerprinter, self.creation, self.overwrite
            )
            seconds["save map"] = time.perf_counter() - started
        return result
