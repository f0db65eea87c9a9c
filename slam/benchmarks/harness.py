"""What every benchmark shares: simulated logs, page-cache warm-up, memory, the odometry-only baseline, the
true-loop gate, the ground truth at a given instant of a sweep, and trajectory figures.

Fair protocol for the peers (``slam.benchmarks.peers``; every side-by-side table states it per row):

- **Same geometry.** Every system reads the frames through locnet-slam's own loader (``open_drive_log``): the
  same float32 points of the ``velodyne/*.bin`` files, cropped to the same ``data`` range. No peer goes
  through KISS-ICP's ``kitti`` dataloader: it turns every point up by 0.205 deg to undo real KITTI's
  elevation calibration error (``kiss_icp_pybind._correct_kitti_scan``), and simulated scans have no such
  error, so it bends their world (a cone: 0.18 m at 50 m range).
- **Same per-point times.** Each system gets the frame's per-point ``times`` (seconds after the frame's
  stamp, ``fields/*.npz``) and deskews with them, each with its own deskew: locnet-slam with
  ``slam.odometry``, the peers with KISS-ICP's. KISS-ICP's generic loader reads ``.bin`` scans without times,
  so through the peers' own command lines they would not deskew at all.
- **Each pose compared at its own instant.** locnet-slam's poses refer to the frame's stamp (the instant the
  ground truth is given for). KISS-ICP normalises the times over the sweep and expresses the deskewed scan,
  hence its pose, at the sweep's last point: ``stamp + max(times)``, ~0.1 s (1 m at 10 m/s) later. Every
  peer builds on KISS-ICP, so its poses are compared with the ground truth at that instant
  (``ground_truth_at``, the simulator's constant-velocity motion within a frame), and its loops with the
  ground-truth relative pose of their anchor frames at those instants.
- **Their own pipelines, their defaults.** Each peer runs its own pipeline's frame loop with its default
  configuration (``peers`` says which). Hz: frames per second of wall time of the whole frame loop, reading
  the frames included, as for locnet-slam's pipelines; CPU Hz: frames per second of the process's CPU time.
  The log is read into the page cache before each system runs, so that none pays the disk alone.

A loop is true when its relative pose is within ``TRUE_LOOP_M`` and ``TRUE_LOOP_DEG`` of the ground truth's.
"""

from __future__ import annotations

import gc
import multiprocessing
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from slam.config import PipelineConfig
from slam.datasets import DriveLog, FrameRange, open_drive_log
from slam.datasets.base import SubsetLog
from slam.mapping import MappingResult, log_start
from slam.metrics import absolute_trajectory_error, kitti_drift
from slam.odometry import Odometry, scaled_motion
from slam.relocalization import RelocalizationPipeline
from slam.sim import simulate_drive
from slam.threads import frame_loop_threads
from slam.types import inv, pose_error

TRUE_LOOP_M, TRUE_LOOP_DEG = 0.5, 2.0
# A revisit stretch: the drive passes within REVISIT_RADIUS of where it was more than REVISIT_SECONDS earlier, for at
# least REVISIT_MIN_LENGTH of travel, without leaving for more than REVISIT_GAP_SECONDS.
REVISIT_RADIUS, REVISIT_SECONDS, REVISIT_MIN_LENGTH, REVISIT_GAP_SECONDS = 3.0, 30.0, 20.0, 5.0

# A loop as the benchmarks judge it: frame a, frame b, and the estimated a_T_b.
FrameLoop = tuple[int, int, np.ndarray]


# --- the machine ---------------------------------------------------------------------------------------------


def load_average() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.1f} / {five:.1f} / {fifteen:.1f} (1/5/15 min) on {os.cpu_count()} cores"


def _status_mib(field: str) -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024  # kB
    raise RuntimeError(f"/proc/self/status has no {field}")


def rss_mib() -> float:
    """The process's resident set size now, MiB."""
    return _status_mib("VmRSS")


def peak_rss_mib() -> float:
    """The process's resident high-water mark, MiB (exact, unlike getrusage, which can lag VmRSS)."""
    return _status_mib("VmHWM")


def peak_rss(fn: Callable, *args, **kwargs):
    """(fn's result, peak RSS in MiB while it ran): Linux resets the high-water mark on clear_refs 5."""
    gc.collect()
    Path("/proc/self/clear_refs").write_text("5")
    result = fn(*args, **kwargs)
    return result, peak_rss_mib()


def read_into_page_cache(folder: Path | str) -> None:
    """Reads every file under ``folder`` once: timings then exclude disk latency, as a live sensor would."""
    for path in sorted(Path(folder).rglob("*")):
        if path.is_file():
            with path.open("rb") as handle:
                while handle.read(1 << 24):
                    pass


# --- simulated logs ------------------------------------------------------------------------------------------


FAMILIES = {"town": "training", "heldout": "held-out"}  # world family -> what it is for


def log_folder(
    logs: Path, route: str, frames: str, session: int = 0, sensor: str = "hdl64", world: str = "town"
) -> Path:
    family = "" if world == "town" else f"-{world}"  # the training family's logs keep their names
    return Path(logs) / f"{route}{family}_{sensor}_s{session}_{frames.replace(':', '-')}"


def simulated_log(
    logs: Path,
    route: str,
    frames: str,
    config: PipelineConfig,
    session: int = 0,
    sensor: str = "hdl64",
    isolate: bool = False,
    world: str = "town",
) -> DriveLog:
    """The simulated drive ``route`` ``frames`` (A:B:STEP) of ``session`` (seed 0) in the ``world`` family,
    simulated into ``logs`` on first use and reused after. ``isolate``: simulate in a child process, so that the
    simulator's world meshes stay out of this process's memory (memory benchmarks)."""
    folder = log_folder(logs, route, frames, session, sensor, world)
    if not folder.exists():
        print(f"simulating {route} {frames} (session {session}, {sensor}, {world} world) into {folder} ...", flush=True)
        args = (route, sensor, session, folder, FrameRange.parse(frames))
        kwargs = {"seed": 0, "progress": False, "world": world}
        if isolate:
            child = multiprocessing.get_context("spawn").Process(target=simulate_drive, args=args, kwargs=kwargs)
            child.start()
            child.join()
            if child.exitcode != 0:
                raise RuntimeError(f"simulating {folder} failed (exit code {child.exitcode})")
        else:
            simulate_drive(*args, **kwargs)
    return open_drive_log(folder, config.data)


# --- the odometry-only baseline ------------------------------------------------------------------------------


@dataclass
class OdometryRun:
    poses: np.ndarray  # (N, 4, 4) at the frames' stamps, the first at the identity
    deltas: np.ndarray  # (N, 4, 4) motion from the previous frame (the identity for the first)
    seconds: float  # wall time of the loop, reading the frames included
    frame_ms: np.ndarray  # (N,) wall time of each registration alone

    @property
    def hz(self) -> float:
        return len(self.poses) / self.seconds


def odometry_only(log, config: PipelineConfig) -> OdometryRun:
    """KISS-ICP odometry alone, as the pipelines run it (``slam.odometry``, deskewed to the stamp) and under the
    same thread limits: the baseline every benchmark measures against. ``log``: a drive log or a list of frames."""
    poses, deltas, frame_ms = [], [], []
    started = time.perf_counter()
    with frame_loop_threads():
        odometry = Odometry(config.odometry, config.data, log_start(log, config))
        for i in range(len(log)):
            frame = log[i]
            registered = time.perf_counter()
            poses.append(odometry.register_frame(frame))
            frame_ms.append(1e3 * (time.perf_counter() - registered))
            deltas.append(odometry.last_delta)
    return OdometryRun(np.stack(poses), np.stack(deltas), time.perf_counter() - started, np.array(frame_ms))


# --- ground truth --------------------------------------------------------------------------------------------


def relocalize_starts(log, prior, config: PipelineConfig, fingerprinter, starts, count: int) -> tuple[list, float]:
    """``RelocalizationPipeline``'s summary of each cold start (``count`` frames of ``log`` from each of ``starts``)
    in ``prior``, and the wall seconds of all the runs."""
    summaries, started = [], time.perf_counter()
    for start in starts:
        frames = SubsetLog(log, np.arange(int(start), min(int(start) + count, len(log))))
        summaries.append(RelocalizationPipeline(frames, prior, config, fingerprinter).run().summary)
    return summaries, time.perf_counter() - started


def relocalized(summary: dict) -> bool:
    """A relocalization run that converged and then stayed within the summary's gate of the truth to its end."""
    return summary["localized"] and summary.get("map_consistent_held_after_convergence", False)


def ground_truth_at(gt: np.ndarray, stamps: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """The ground-truth poses at ``stamps[i] + offsets[i]``: frame i's pose moved by that share of the motion to
    frame i + 1 at constant velocity, as the simulator moves the sensor during a sweep (the last frame continues
    its predecessor's motion, as the simulator's last scan does)."""
    gt, stamps, offsets = np.asarray(gt, float), np.asarray(stamps, float), np.asarray(offsets, float)
    if len(gt) < 2:
        raise ValueError("the ground truth at an instant needs at least two frames")
    out = np.empty_like(gt)
    for i in range(len(gt)):
        j = min(i, len(gt) - 2)  # the motion frame j -> j + 1
        share = offsets[i] / (stamps[j + 1] - stamps[j])
        out[i] = gt[i] @ scaled_motion(inv(gt[j]) @ gt[j + 1], share)
    return out


def loop_error(truth: np.ndarray, loop: FrameLoop) -> tuple[float, float]:
    """Translation (m) and rotation (deg) of a loop's a_T_b against the ground truth's inv(truth[a]) @ truth[b]."""
    a, b, a_T_b = loop
    translation, rotation = pose_error(inv(truth[a]) @ truth[b], a_T_b)
    return translation, float(np.degrees(rotation))


def is_true_loop(truth: np.ndarray, loop: FrameLoop) -> bool:
    translation, rotation = loop_error(truth, loop)
    return translation <= TRUE_LOOP_M and rotation <= TRUE_LOOP_DEG


def count_true_loops(truth: np.ndarray, loops: list[FrameLoop]) -> int:
    return sum(is_true_loop(truth, loop) for loop in loops)


def revisit_stretches(
    truth: np.ndarray,
    period: float = 0.1,
    radius: float = REVISIT_RADIUS,
    seconds: float = REVISIT_SECONDS,
    min_length: float = REVISIT_MIN_LENGTH,
    gap: float = REVISIT_GAP_SECONDS,
) -> list[tuple[int, int]]:
    """(first, last) frames of each stretch where the drive returns to a place: frames within ``radius`` of a
    frame more than ``seconds`` earlier (ground truth), split where more than ``gap`` seconds pass between two
    such frames, kept when at least ``min_length`` long (a crossing street touches a place for a few metres)."""
    positions = truth[:, :3, 3]
    pairs = cKDTree(positions).query_pairs(radius, output_type="ndarray")
    later = np.unique(pairs[np.abs(pairs[:, 1] - pairs[:, 0]) * period > seconds].max(axis=1, initial=0))
    if not len(later):
        return []
    breaks = np.flatnonzero(np.diff(later) * period > gap)
    stretches = zip(np.r_[later[0], later[breaks + 1]], np.r_[later[breaks], later[-1]])
    travel = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(positions, axis=0), axis=1))]
    return [(int(a), int(b)) for a, b in stretches if travel[b] - travel[a] >= min_length]


def closed_stretches(truth: np.ndarray, loops: list[FrameLoop], stretches: list[tuple[int, int]]) -> list[bool]:
    """Per stretch: whether a true loop ties one of its frames to an earlier one."""
    later = [max(a, b) for a, b, a_T_b in loops if is_true_loop(truth, (a, b, a_T_b))]
    return [any(first <= frame <= last for frame in later) for first, last in stretches]


def mapping_loops(result: MappingResult) -> list[FrameLoop]:
    """The mapping pipeline's accepted loops as frame pairs: (match frame, query frame, match_T_query)."""
    frame = {keyframe.id: keyframe.frame_index for keyframe in result.keyframes}
    return [(frame[lc.match], frame[lc.query], lc.match_T_query) for lc in result.loops if lc.accepted]


def trajectory_figures(truth: np.ndarray, poses: np.ndarray) -> tuple[float, float | None]:
    """ATE RMSE (m, after SE(3) alignment) and KITTI drift (%, None below 100 m) of ``poses`` against ``truth``."""
    truth = inv(truth[0]) @ truth
    drift = kitti_drift(truth, poses)
    return absolute_trajectory_error(truth, poses).rmse, None if drift is None else drift.translation_percent
