"""Relocalization benchmark on simulated drives of the real KITTI trajectories (paper Sec. IV-D).

For each sequence: session 0 is simulated and mapped (``locnet-slam map`` when that command exists, else
``--mapping ground-truth``: keyframes every 2 m at their true poses, a perfect-map upper bound), session 1 is
simulated, and the relocalizer starts at ``--starts`` random frames, each run for ``--frames`` frames.
Odometry deltas and fingerprints of session 1 are computed once and shared by all starts and by the
top-1 / top-k variants. Prints per sequence and variant: success rate (converged, then within 1 m / 2 deg
of the truth to the end), distance and time to convergence (median, p95), tracking share (position error
< 0.1 m and heading error < 0.2 deg, as the paper counts them; also with the full 3-D rotation error, stricter),
MCL ms per frame, wall ms per tracking frame (the whole step: fingerprint match and ICP); writes the
localization probability vs distance travelled curve (PNG). ``--variant`` compares reloc settings on the same
starts; each session's inputs are cached on disk next to its log.

  .venv/bin/python tools/bench_reloc.py --routes kitti06 town --starts 50 --frames 40
  .venv/bin/python tools/bench_reloc.py --routes kitti02 --variant "strict:heading_min_fitness=0.6,heading_margin=1"
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import open3d as o3d

from locnet.inference import DEFAULT_WEIGHTS
from slam.config import PipelineConfig, RelocConfig
from slam.datasets import open_drive_log
from slam.datasets.base import FrameRange
from slam.fingerprints import load_fingerprinter
from slam.map_io import PriorMap, load_prior_map
from slam.odometry import Odometry
from slam.relocalization.pipeline import (
    CONVERGED,
    TRACKING,
    Relocalizer,
    _first_pose,
    ground_truth_in_map_frame,
    keyframe_ground_truth,
    map_consistent_ground_truth,
    submap_source,
)
from slam.relocalization.tracking import voxelized_scan
from slam.sim.simulate import simulate_drive
from slam.types import heading_error, pose_error, transform_points


def simulated(cache: Path, route: str, session: int, sensor: str, frames: str) -> Path:
    out = cache / f"{route}s{session}_{sensor}_{frames.replace(':', '-')}"
    if not out.exists():
        simulate_drive(route, sensor, session, out, frames=FrameRange.parse(frames), progress=True)
    return out


def ground_truth_map(log_path: Path, config: PipelineConfig, fingerprinter) -> PriorMap:
    log = open_drive_log(log_path, config.data)
    keyframes = np.flatnonzero(_every(log.gt_poses, config.keyframes.distance))
    cloud, fingerprints = o3d.geometry.PointCloud(), []
    for i in keyframes:
        frame = log[int(i)]
        fingerprints.append(fingerprinter(frame))
        part = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(transform_points(log.gt_poses[i], frame.points)))
        cloud = (cloud + part.voxel_down_sample(config.map.map_voxel)).voxel_down_sample(config.map.map_voxel)
    return PriorMap(
        path=log_path, manifest={"created": {"input": str(log_path)}}, keyframe_ids=np.arange(len(keyframes)),
        keyframe_poses=log.gt_poses[keyframes], keyframe_stamps=keyframes * 0.1, keyframe_frames=keyframes,
        fingerprints=np.array(fingerprints, np.float32), map_cloud=np.asarray(cloud.points), loops=[],
        fingerprint_method=fingerprinter.method, weights_sha256=fingerprinter.weights_sha256,
    )  # fmt: skip


def _every(poses: np.ndarray, distance: float) -> np.ndarray:
    keep, last = np.zeros(len(poses), bool), None
    for i, p in enumerate(poses[:, :3, 3]):
        if last is None or np.linalg.norm(p - last) >= distance:
            keep[i], last = True, p
    return keep


def cached_session_inputs(
    cache: Path, name: str, log, config: PipelineConfig, fingerprinter, needed: set[int]
) -> tuple[dict, np.ndarray]:
    """``session_inputs`` kept on disk next to the logs, so that comparing configurations on the same starts
    does not redo a session's odometry (minutes); keyed by everything they depend on."""
    depends = (str(log.path), sorted(needed), config.odometry.model_dump_json(), config.data.model_dump_json(),
               config.reloc.icp_voxel, fingerprinter.weights_sha256)  # fmt: skip
    key = hashlib.sha256(repr(depends).encode()).hexdigest()[:16]
    path = cache / f"inputs_{name}_{key}.npz"
    if path.is_file():
        with np.load(path) as data:
            frames = {int(i): (data[f"scan_{i}"], data[f"fingerprint_{i}"], data[f"delta_{i}"]) for i in data["frames"]}
            return frames, data["stamps"]
    frames, stamps = session_inputs(log, config, fingerprinter, needed)
    arrays = {"frames": np.array(sorted(frames)), "stamps": stamps}
    for i, (scan, fingerprint, delta) in frames.items():
        arrays |= {f"scan_{i}": scan, f"fingerprint_{i}": fingerprint, f"delta_{i}": delta}
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **arrays)
    tmp.replace(path)
    return frames, stamps


def session_inputs(log, config: PipelineConfig, fingerprinter, needed: set[int]) -> tuple[dict, np.ndarray]:
    """Per needed frame: its deskewed scan, fingerprint, and the odometry delta from the previous frame; and
    every frame's stamp.

    Odometry runs over the whole session (KISS-ICP is sequential); only the needed frames are kept, their
    scans voxelized at ``reloc.icp_voxel`` as float32 (the relocalizer voxelizes at that size first anyway),
    so that a full KITTI session fits in memory (~0.2 MB per frame instead of ~3 MB)."""
    odometry = Odometry(config.odometry, config.data)
    frames, stamps = {}, np.empty(len(log))
    for i in range(len(log)):
        frame = log[i]
        odometry.register_frame(frame)
        stamps[i] = frame.stamp
        if i in needed:
            scan = np.asarray(voxelized_scan(odometry.last_scan, config.reloc.icp_voxel).points, dtype=np.float32)
            frames[i] = (scan, fingerprinter(frame), odometry.last_delta if i else np.eye(4))
    return frames, stamps


def run_start(prior, inputs, gt, start, count, config, travelled, stamps):
    relocalizer = Relocalizer(
        prior.keyframe_poses, prior.fingerprints, prior.map_cloud, config.reloc, submap_source(prior)
    )
    statuses, errors, headings, mcl, track_ms = [], [], [], [], []
    for i in range(start, start + count):
        points, fingerprint, delta = inputs[i]
        started = time.perf_counter()
        state = relocalizer.step(points, fingerprint, None if i == start else delta)
        if state.status == TRACKING:
            track_ms.append(1e3 * (time.perf_counter() - started))
        statuses.append(state.status)
        errors.append(pose_error(gt[i], state.pose))
        headings.append(heading_error(gt[i], state.pose))
        if state.mcl_seconds:
            mcl.append(state.mcl_seconds)
    statuses, errors, headings = np.array(statuses), np.array(errors), np.degrees(headings)
    converged = np.flatnonzero(statuses == CONVERGED)
    tracked = np.isin(statuses, [CONVERGED, TRACKING])
    result = {"converged": bool(len(converged)), "mcl": mcl, "track_ms": track_ms}
    if len(converged):
        c = int(converged[0])
        after = errors[c:]
        result["success"] = bool(np.all((after[:, 0] < 1.0) & (np.degrees(after[:, 1]) < 2.0)))
        result["distance"] = float(travelled[start + c] - travelled[start])
        result["frames"] = c
        result["seconds"] = float(stamps[start + c] - stamps[start])
        near = errors[tracked, 0] < 0.1
        result["fine"] = float(np.mean(near & (headings[tracked] < 0.2)))
        result["fine_rotation"] = float(np.mean(near & (np.degrees(errors[tracked, 1]) < 0.2)))
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--routes", nargs="+", default=["kitti00", "kitti02", "kitti05", "kitti06", "kitti08"])
    parser.add_argument("--sim-frames", default="::2", help="frames of each route to simulate (A:B:STEP)")
    parser.add_argument(
        "--query-frames", default=None,
        help="frames of the relocalized session (default: --sim-frames; ::1 is the sensor rate, ~2.6 MB per HDL-64 frame on disk)",
    )  # fmt: skip
    parser.add_argument("--starts", type=int, default=50)
    parser.add_argument("--frames", type=int, default=60, help="frames per start")
    parser.add_argument("--sensor", default="hdl64")
    parser.add_argument("--session", type=int, default=1)
    parser.add_argument("--top-k", nargs="+", type=int, default=[1])
    parser.add_argument("--mapping", choices=["pipeline", "ground-truth"], default="pipeline")
    parser.add_argument("--cache", type=Path, default=Path("tools/output/bench_logs/reloc"))
    parser.add_argument("--plot", type=Path, default=Path("tools/output/bench_reloc.png"))
    parser.add_argument("--markdown", type=Path, default=Path("tools/output/bench_reloc.md"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--variant", action="append", default=[], metavar="LABEL:KEY=VALUE,...",
        help="also run with these reloc settings on the same starts, e.g. 'wide:heading_spread=12,min_frames=3' "
        "(repeatable; the defaults always run as 'default')",
    )  # fmt: skip
    args = parser.parse_args()
    variants = {"default": {}} | dict(parse_variant(v) for v in args.variant)
    config = PipelineConfig().finalize()
    args.cache.mkdir(parents=True, exist_ok=True)
    curves, rows = {}, []
    for route in args.routes:
        map_log = simulated(args.cache, route, 0, args.sensor, args.sim_frames)
        query_log = simulated(args.cache, route, args.session, args.sensor, args.query_frames or args.sim_frames)
        if args.mapping == "pipeline":
            map_dir = args.cache / f"map_{map_log.name}"
            if not map_dir.exists():
                subprocess.run(
                    [str(Path(sys.executable).parent / "locnet-slam"), "map", str(map_log), "--out", str(map_dir)],
                    check=True,
                )
            prior = load_prior_map(map_dir)
            fingerprinter = load_fingerprinter(prior.fingerprint_method, None, config)
        else:
            fingerprinter = load_fingerprinter(
                "locnet" if DEFAULT_WEIGHTS.is_file() else "fast-histogram", None, config
            )
            prior = ground_truth_map(map_log, config, fingerprinter)
        log = open_drive_log(query_log, config.data)
        gt = ground_truth_in_map_frame(log, prior.manifest, _first_pose(prior))
        if gt is None:
            raise SystemExit(f"{query_log}: no ground truth in the map frame (sim.json world_T_origin missing)")
        keyframe_gt = keyframe_ground_truth(prior) if args.mapping == "pipeline" else prior.keyframe_poses
        reference = (
            map_consistent_ground_truth(gt, prior.keyframe_poses, keyframe_gt) if keyframe_gt is not None else gt
        )
        started = time.perf_counter()
        starts = np.random.default_rng(args.seed).integers(0, max(len(log) - args.frames, 1), args.starts)
        count = min(args.frames, len(log))
        needed = {int(s) + k for s in starts for k in range(count)}
        inputs, stamps = cached_session_inputs(args.cache, query_log.name, log, config, fingerprinter, needed)
        travelled = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1))]
        print(
            f"{route}: {len(log)} frames, {len(prior)} keyframes, inputs {time.perf_counter() - started:.0f} s",
            flush=True,
        )
        for (label, settings), k in itertools.product(variants.items(), args.top_k):
            variant = config.model_copy(update={"reloc": config.reloc.model_copy(update=settings | {"top_k": k})})
            runs = [run_start(prior, inputs, reference, int(s), count, variant, travelled, stamps) for s in starts]
            done = [r for r in runs if r["converged"]]
            distances = np.array([r["distance"] for r in done]) if done else np.array([np.nan])
            seconds = np.array([r["seconds"] for r in done]) if done else np.array([np.nan])
            success20 = np.mean([r["converged"] and r["success"] and r["distance"] <= 20.0 for r in runs])
            fine = np.mean([r["fine"] for r in done]) if done else float("nan")
            fine_rotation = np.mean([r["fine_rotation"] for r in done]) if done else float("nan")
            mcl_ms = 1000 * np.mean(np.concatenate([r["mcl"] for r in runs]))
            track_ms = (
                np.concatenate([r["track_ms"] for r in runs])
                if any(r["track_ms"] for r in runs)
                else np.array([np.nan])
            )
            row = {
                "route": route, "frames": f"{len(log)} ({args.query_frames or args.sim_frames}, {args.sensor})", "starts": len(runs),
                "variant": label, "top-k": k, "converged": f"{len(done)}/{len(runs)}", "success within 20 m": f"{100 * success20:.0f} %",
                "convergence median / p95 (m)": f"{np.median(distances):.1f} / {np.percentile(distances, 95):.1f}",
                "median / p95 (s)": f"{np.median(seconds):.1f} / {np.percentile(seconds, 95):.1f}",
                "tracking < 0.1 m & 0.2 deg heading": f"{100 * fine:.1f} %",
                "... & 0.2 deg 3-D rotation": f"{100 * fine_rotation:.1f} %",
                "MCL ms/frame": f"{mcl_ms:.2f} ({config.reloc.particles} particles)",
                "tracking frame ms median / p95": f"{np.median(track_ms):.0f} / {np.percentile(track_ms, 95):.0f}",
            }  # fmt: skip
            rows.append(row)
            print("  " + ", ".join(f"{key}: {value}" for key, value in row.items()))
            curves[f"{route} top-{k}" + ("" if label == "default" else f" {label}")] = [
                r["distance"] if r["converged"] and r["success"] else np.inf for r in runs
            ]
        write_markdown(args, rows)  # after every route: an interrupted run keeps what it measured
        plot_curves(curves, args.plot)


def parse_variant(text: str) -> tuple[str, dict]:
    """'label:key=value,key=value' -> (label, {key: value}) with the values validated as RelocConfig fields."""
    label, _, assignments = text.partition(":")
    settings = dict(item.split("=", 1) for item in assignments.split(",") if item)
    unknown = set(settings) - set(RelocConfig.model_fields)
    if not label or unknown:
        raise SystemExit(
            f"--variant {text!r}: expected LABEL:KEY=VALUE,... with RelocConfig keys (unknown: {sorted(unknown)})"
        )
    return label, RelocConfig(**settings).model_dump(include=set(settings))


def write_markdown(args, rows: list[dict]) -> None:
    command = "tools/bench_reloc.py " + " ".join(sys.argv[1:])
    lines = ["Simulated scans on real trajectories (KITTI poses, the project's simulator); session "
             f"{args.session} relocalized in the map of session 0.", "",
             f"Command: `{command}` (map: {args.mapping}; errors against the truth expressed through the nearest "
             "map keyframe, i.e. relative to the map's own drift)", "",
             "| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]  # fmt: skip
    lines += ["| " + " | ".join(str(v) for v in row.values()) + " |" for row in rows]
    args.markdown.parent.mkdir(parents=True, exist_ok=True)
    args.markdown.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.markdown}")


def plot_curves(curves: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.figure()  # redrawn after every route
    grid = np.linspace(0, 50, 101)
    for name, distances in curves.items():
        plt.plot(grid, [np.mean(np.array(distances) <= g) for g in grid], label=name)
    plt.xlabel("distance travelled (m)")
    plt.ylabel("localization probability")
    plt.legend()
    plt.grid(True)
    path.parent.mkdir(parents=True, exist_ok=True)
    plt.title("relocalization: simulated scans on real trajectories")
    plt.savefig(path, dpi=120)
    plt.close()
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
