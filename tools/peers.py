"""Peer SLAM systems run on a drive log, for the side-by-side benchmarks (tools/bench.py, tools/bench_mapping.py).

Each runs the peer's own pipeline with its defaults and its own deskew (so it needs a full-rate log: on a
frame-thinned one its constant-velocity deskew spreads several frames of motion over one sweep) and returns
its per-frame poses, Hz (frame reading included, as for every system benchmarked here), the loop closures
it accepted and how many of them are true: within 0.5 m and 2 deg of the ground-truth relative pose.
``peak_rss`` measures any of them (or our pipeline) the same way; ``read_into_page_cache`` before each run
makes every system read the log from memory (otherwise the first one alone pays the disk: cold, reading a
simulated HDL-64 frame took 20-33 ms here against 10 ms warm).
"""

from __future__ import annotations

import contextlib
import gc
import io
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from slam.types import inv, pose_error


def _status_kib(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise RuntimeError(f"/proc/self/status has no {field}")


def read_into_page_cache(folder: Path | str) -> None:
    """Reads every file under ``folder`` once (timings then exclude disk latency, as a live sensor would)."""
    for path in sorted(Path(folder).rglob("*")):
        if path.is_file():
            with path.open("rb") as handle:
                while handle.read(1 << 24):
                    pass


def peak_rss(fn: Callable, *args, **kwargs):
    """(fn's result, peak RSS in MiB while it ran): Linux resets the high-water mark on clear_refs 5."""
    gc.collect()
    Path("/proc/self/clear_refs").write_text("5")
    result = fn(*args, **kwargs)
    return result, _status_kib("VmHWM") / 1024


def within_gate(gt: np.ndarray, a: int, b: int, a_T_b: np.ndarray) -> bool:
    translation, rotation = pose_error(inv(gt[a]) @ gt[b], a_T_b)
    return translation <= 0.5 and np.degrees(rotation) <= 2.0


def kiss_slam_peer(log) -> dict | str:
    """KISS-SLAM with its defaults, recording each closure's constraint; or why it could not run."""
    try:
        from kiss_slam.config.config import load_config as kiss_slam_config
        from kiss_slam.slam import KissSLAM
    except ImportError as exc:
        return f"not run: {exc}"
    slam = KissSLAM(kiss_slam_config(None))
    accepted = []
    compute = slam.closer.compute

    def recording(query_id, points, graph):
        result = compute(query_id, points, graph)
        if result[0]:
            accepted.append(result[1:])  # (reference id, query id, query_T_reference)
        return result

    slam.closer.compute = recording
    started = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):  # it prints every closure attempt
        for frame in (log[i] for i in range(len(log))):  # read inside the timing, as every system here
            slam.process_scan(frame.points, frame.times if frame.times is not None else np.array([]))
        slam.generate_new_node()
    seconds = time.perf_counter() - started
    # Local map k is anchored at the last frame of map k-1 (map 0 at frame 0); its trajectory lists its frames.
    anchors, frame = {}, 0
    for node in slam.local_map_graph.local_maps():
        anchors[node.id] = frame
        frame += len(node.local_trajectory) - 1
    true = int(sum(within_gate(log.gt_poses, anchors[q], anchors[r], T) for r, q, T in accepted))
    return {"poses": np.stack(slam.poses)[: len(log)], "hz": len(log) / seconds, "loops": len(accepted), "true": true}


def map_closures_peer(log) -> dict | str:
    """MapClosures' own pipeline loop (map_closures.pipeline, without its files): KISS-ICP, 100 m density
    maps, closures above its inlier threshold; it does no pose-graph optimization, so its trajectory is its
    odometry."""
    try:
        from kiss_icp.config import KISSConfig
        from kiss_icp.kiss_icp import KissICP
        from map_closures.config import MapClosuresConfig
        from map_closures.map_closures import MapClosures
        from map_closures.voxel_map import VoxelMap
    except ImportError as exc:
        return f"not run: {exc}"
    closures_config = MapClosuresConfig()
    detector = MapClosures(closures_config)
    kiss_config = KISSConfig()
    kiss_config.mapping.voxel_size, kiss_config.data.max_range = 1.0, 100.0
    odometry = KissICP(kiss_config)
    local_map = VoxelMap(closures_config.density_map_resolution, kiss_config.data.max_range)
    poses, anchors, found = [], [0], []
    map_pose = np.eye(4)
    started = time.perf_counter()
    for index in range(len(log)):
        frame = log[index]
        deskewed, _ = odometry.register_frame(frame.points, frame.times if frame.times is not None else np.array([]))
        pose = odometry.last_pose.copy()
        poses.append(pose)
        frame_to_map = inv(map_pose) @ pose
        local_map.integrate_frame(deskewed, frame_to_map)
        if np.linalg.norm(frame_to_map[:3, 3]) > kiss_config.data.max_range or index == len(log) - 1:
            map_id = len(anchors) - 1
            for closure in detector.get_closures(map_id, local_map.point_cloud()):
                if closure.number_of_inliers > closures_config.inliers_threshold:
                    found.append((closure.source_id, closure.target_id, np.asarray(closure.pose)))
            local_map.remove_far_away_points(frame_to_map[:3, 3])
            kept = local_map.point_cloud()
            local_map.clear()
            local_map.integrate_frame(kept, inv(pose) @ map_pose)
            map_pose = pose
            anchors.append(index)
    seconds = time.perf_counter() - started
    # closure.pose maps the source local map into the target's: target_T_source.
    true = int(sum(within_gate(log.gt_poses, anchors[t], anchors[s], T) for s, t, T in found))
    return {"poses": np.stack(poses), "hz": len(log) / seconds, "loops": len(found), "true": true}
