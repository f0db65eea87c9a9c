"""The peer SLAM systems on a drive log, under the fair protocol of ``slam.benchmarks.harness``.

Each runner feeds the peer's own pipeline the frames locnet-slam reads (``PeerDataset``: points and per-point
times through ``open_drive_log``) and runs that pipeline's frame loop with its defaults:

- ``kiss_icp``: ``kiss_icp.pipeline.OdometryPipeline`` (``kiss_icp_pipeline``'s loop): odometry alone.
- ``kiss_slam``: ``kiss_slam.pipeline.SlamPipeline`` (``kiss_slam_pipeline``'s loop, its final fine-grained
  pose-graph optimization included): local maps every 100 m, MapClosures candidates checked by ICP overlap.
- ``map_closures``: ``map_closures.pipeline.MapClosurePipeline``: KISS-ICP with 100 m density maps and the
  closures above its inlier threshold; it does no pose-graph optimization, so its trajectory is its odometry.

Only the frame loop (each pipeline's ``_run_pipeline``) runs: their ``run()`` adds their own evaluation and
writes result files and plots (KISS-SLAM's trajectory PNG at 2000 dpi), which are not SLAM work. The peers
are optional dependencies (``pip install 'locnet-slam[peers]'``); a runner returns why it could not run.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import io
import os
import resource
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from slam.benchmarks.harness import FrameLoop, count_true_loops, ground_truth_at
from slam.datasets.kitti import read_calib_tr
from slam.types import inv

LOADER = "locnet-slam's loader (.bin as written)"


class PeerDataset:
    """A drive log as KISS-ICP's dataloaders present one, ``dataset[i] -> (points, per-point times)``, also
    recording each frame's stamp and its last point's time (the instant KISS-ICP's deskew refers to).

    ``times=False`` gives no times, as KISS-ICP's generic and ``kitti`` loaders do for ``.bin`` scans: KISS-ICP
    then does not deskew."""

    def __init__(self, log, times: bool = True):
        self.log, self.times = log, times
        self.sequence_id = Path(log.path).name
        self.stamps = np.full(len(log), np.nan)
        self.sweep_ends = np.zeros(len(log))  # seconds after the stamp

    def __len__(self) -> int:
        return len(self.log)

    def __getitem__(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        frame = self.log[index]
        self.stamps[index] = frame.stamp
        if self.times and frame.times is not None and len(frame.times):
            self.sweep_ends[index] = float(frame.times.max())
            return frame.points, frame.times
        return frame.points, np.array([])

    @property
    def deskew(self) -> str:
        return "its own (KISS-ICP constant velocity), per-point times" if self.times else "none (no per-point times)"

    def truth(self) -> np.ndarray | None:
        """The log's ground truth at the instants the peer's poses refer to: the sweep's last point with times,
        the stamp without (KISS-ICP's own evaluation then compares at the stamp)."""
        gt = self.log.gt_poses
        return None if gt is None else ground_truth_at(gt, self.stamps, self.sweep_ends)


@dataclass
class PeerRun:
    system: str
    loader: str
    deskew: str
    poses: np.ndarray  # (N, 4, 4), the first at the identity
    truth: np.ndarray | None  # the ground truth at the instants the poses refer to
    seconds: float  # wall time of the frame loop, reading the frames included
    cpu_seconds: float  # the process's CPU time over it
    loops: list[FrameLoop] | None = None  # accepted closures; None: the system closes no loops

    @property
    def hz(self) -> float:
        return len(self.poses) / self.seconds

    @property
    def cpu_hz(self) -> float:
        return len(self.poses) / self.cpu_seconds

    @property
    def true_loops(self) -> int | None:
        return None if self.loops is None or self.truth is None else count_true_loops(self.truth, self.loops)


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Swallows the peers' progress bars and per-closure prints, those of their C++ parts included."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 1)
        os.dup2(null.fileno(), 2)
        try:
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                yield
        finally:
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])


def _timed_quietly(loop: Callable[[], None]) -> tuple[float, float]:
    """Wall and CPU seconds of ``loop()``, run quietly."""
    with _quiet():
        started, cpu = time.perf_counter(), time.process_time()
        loop()
        return time.perf_counter() - started, time.process_time() - cpu


def kiss_icp(log, times: bool = True) -> PeerRun | str:
    """KISS-ICP odometry with its defaults (its ``kiss_icp_pipeline`` frame loop)."""
    try:
        from kiss_icp.pipeline import OdometryPipeline
    except ImportError as exc:
        return f"not run: {exc}"
    dataset = PeerDataset(log, times)
    pipeline = OdometryPipeline(dataset)
    seconds, cpu = _timed_quietly(pipeline._run_pipeline)
    return PeerRun("kiss-icp", LOADER, dataset.deskew, pipeline.poses.copy(), dataset.truth(), seconds, cpu)


def kiss_slam(log, times: bool = True) -> PeerRun | str:
    """KISS-SLAM with its defaults (its ``kiss_slam_pipeline`` frame loop); each accepted closure's constraint is
    recorded as the loop closer returns it (query_T_reference between the two local maps' key poses)."""
    try:
        from kiss_slam.pipeline import SlamPipeline
    except ImportError as exc:
        return f"not run: {exc}"
    dataset = PeerDataset(log, times)
    pipeline = SlamPipeline(dataset)
    closer, accepted = pipeline.kiss_slam.closer, []
    compute = closer.compute

    def recording(query_id, points, graph):
        is_good, reference_id, query, constraint = compute(query_id, points, graph)
        if is_good:
            accepted.append((query, reference_id, np.asarray(constraint)))
        return is_good, reference_id, query, constraint

    closer.compute = recording
    seconds, cpu = _timed_quietly(pipeline._run_pipeline)
    # Local map k is anchored at the last frame of map k - 1 (map 0 at frame 0); its trajectory lists its frames.
    anchors, frame = {}, 0
    for node in pipeline.kiss_slam.local_map_graph.local_maps():
        anchors[node.id] = frame
        frame += len(node.local_trajectory) - 1
    poses = np.asarray(pipeline.poses)
    if len(poses) != len(log):
        raise RuntimeError(f"KISS-SLAM returned {len(poses)} poses for {len(log)} frames")
    loops = [(anchors[q], anchors[r], constraint) for q, r, constraint in accepted]
    return PeerRun("kiss-slam", LOADER, dataset.deskew, poses, dataset.truth(), seconds, cpu, loops)


def map_closures(log, times: bool = True) -> PeerRun | str:
    """MapClosures with its defaults (its pipeline's frame loop); a closure's pose maps the source local map
    into the target's (target_T_source, each local map in the frame of its first scan)."""
    try:
        from map_closures.pipeline import MapClosurePipeline
    except ImportError as exc:
        return f"not run: {exc}"
    dataset = PeerDataset(log, times)
    pipeline = MapClosurePipeline(dataset, config_path=None, results_dir=None)
    seconds, cpu = _timed_quietly(pipeline._run_pipeline)
    anchors = [int(first) for first, _ in pipeline.data.local_maps_scan_index_range]
    loops = [(anchors[int(c[1])], anchors[int(c[0])], np.asarray(c[2:]).reshape(4, 4)) for c in pipeline.data.closures]
    return PeerRun(
        "map-closures", LOADER, dataset.deskew, pipeline.odom_poses.copy(), dataset.truth(), seconds, cpu, loops
    )


def command_line(system: str, log, loader: str, workdir: Path) -> PeerRun | str:
    """The peer's own command line (``kiss_icp_pipeline`` or ``kiss_slam_pipeline``, defaults) on the log's KITTI
    sequence folder: with ``loader='kitti'`` its KITTI dataloader (elevation correction included), with
    ``'generic'`` its generic loader on the ``velodyne/`` folder. Neither gives per-point times for ``.bin``
    scans, so it does not deskew; its poses are read back from its results (``kitti``: from the camera frame
    into the LiDAR's) and compared at the stamps. Seconds: the whole command, start-up and result files
    included; CPU: the child's."""
    executable = Path(sys.executable).with_name(f"{system.replace('-', '_')}_pipeline")
    if not executable.is_file():
        return f"not run: no {executable.name} next to {sys.executable}"
    sequence = Path(log.path)  # .../sequences/XX
    if loader == "kitti":
        arguments = ["--dataloader", "kitti", "--sequence", sequence.name, str(sequence.parents[1])]
    else:
        arguments = ["--dataloader", "generic", str(sequence / "velodyne")]
    workdir.mkdir(parents=True, exist_ok=True)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.perf_counter()
    completed = subprocess.run([str(executable), *arguments], cwd=workdir, capture_output=True, text=True)
    seconds = time.perf_counter() - started
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if completed.returncode:
        return f"failed ({completed.returncode}): {completed.stderr.strip().splitlines()[-1:]}"
    results = workdir / ("results" if system == "kiss-icp" else "slam_output") / "latest"
    poses = np.load(next(results.glob("*_poses.npy")))
    if loader == "kitti":
        Tr = read_calib_tr(sequence / "calib.txt")
        poses = inv(Tr) @ poses @ Tr
    cpu = after.ru_utime + after.ru_stime - children.ru_utime - children.ru_stime
    truth = log.gt_poses
    return PeerRun(system, f"its `{loader}` loader", "none (no per-point times)", poses, truth, seconds, cpu, None)


def installed_versions() -> dict[str, str]:
    """The installed version of each peer's package (its distribution is named as its system here)."""
    versions = {}
    for system in PEERS:
        try:
            versions[system] = importlib.metadata.version(system)
        except importlib.metadata.PackageNotFoundError:
            versions[system] = "not installed"
    return versions


PEERS: dict[str, Callable] = {"kiss-icp": kiss_icp, "kiss-slam": kiss_slam, "map-closures": map_closures}
