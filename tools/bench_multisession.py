"""Multi-session benchmark: simulated KITTI 00, frames 2240:3440 (a stretch around a revisit, as in
tools/bench_mapping.py), session 0 mapped, then extended with session 1 (the simulator's later drive of the route:
beside the route, with a changed world; ``map --prior``). Each session is also mapped on its own.

Per session it prints the ATE RMSE of its single-session map (aligned to its truth by SE(3), as the mapping
benchmark) and of the same session in the extended map, there both aligned on its own and with ONE SE(3)
alignment of every session's poses to their truths together (a session placed wrongly in the map cannot hide
behind an alignment of its own). Then the share of session 1's frames within 0.5 m of the truth (under that joint
alignment), and the accepted loops of the extended map, within and between sessions, with the false ones
(ground-truth relative-pose error over 0.5 m or 2 deg). Logs are simulated once into tools/output/bench_logs
(gitignored; ``slam.benchmarks.harness``), the maps go to tools/output/bench_logs/bench_multisession_maps
(``--reuse-maps``: figures from the maps already there, no mapping run); the table goes to
tools/output/bench_multisession.md.

    .venv/bin/python tools/bench_multisession.py
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from slam.benchmarks.harness import is_true_loop, load_average, peak_rss, read_into_page_cache, simulated_log
from slam.config import load_config
from slam.fingerprints import load_fingerprinter
from slam.map_io import load_prior_map
from slam.mapping import MappingPipeline
from slam.metrics import absolute_trajectory_error, align_se3
from slam.multisession import read_map_graph
from slam.relocalization import first_pose
from slam.sim.truth import keyframe_ground_truth, session_ground_truth
from slam.types import inv

OUTPUT = Path(__file__).resolve().parent / "output"
LOGS = OUTPUT / "bench_logs"


def map_log(log, config, fingerprinter, out: Path, reuse: bool, prior: Path | None = None) -> str:
    """Map ``log`` into ``out`` (extending ``prior``) unless ``reuse`` finds a map there; says what the run took."""
    if reuse and (out / "manifest.json").is_file():
        return f"{out.name}: reused"
    read_into_page_cache(log.path)
    started = time.perf_counter()
    prior_map = None if prior is None else load_prior_map(prior)
    pipeline = MappingPipeline(log, config, fingerprinter, out=out, overwrite=True, prior=prior_map)
    _, rss = peak_rss(pipeline.run)
    return f"{out.name}: {time.perf_counter() - started:.0f} s, peak RSS {rss:.0f} MiB ({load_average()})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--route", default="kitti00")
    parser.add_argument("--frames", default="2240:3440")
    parser.add_argument("--reuse-maps", action="store_true", help="figures from the maps already written")
    args = parser.parse_args()
    config, fingerprinter = load_config(), load_fingerprinter("locnet")
    maps = LOGS / "bench_multisession_maps"
    logs = [simulated_log(LOGS, args.route, args.frames, config, session=k) for k in (0, 1)]
    print(load_average(), flush=True)
    runs = [map_log(log, config, fingerprinter, maps / f"s{k}", args.reuse_maps) for k, log in enumerate(logs)]
    runs.append(map_log(logs[1], config, fingerprinter, maps / "s0+s1", args.reuse_maps, maps / "s0"))
    print("\n".join(runs), flush=True)

    single = []
    for k, log in enumerate(logs):
        own = load_prior_map(maps / f"s{k}")
        single.append(absolute_trajectory_error(inv(log.gt_poses[0]) @ log.gt_poses, own.frame_poses).rmse)
    extended = load_prior_map(maps / "s0+s1")
    origin = first_pose(extended)
    truths = [session_ground_truth(extended.manifest, k, origin) for k in (0, 1)]
    estimates = [extended.session_poses(k) for k in (0, 1)]
    alone = [absolute_trajectory_error(t, e).rmse for t, e in zip(truths, estimates)]
    alignment = align_se3(np.concatenate(truths), np.concatenate(estimates))
    joint = [absolute_trajectory_error(t, alignment @ e, align=False).rmse for t, e in zip(truths, estimates)]
    errors = np.linalg.norm((alignment @ estimates[1])[:, :3, 3] - truths[1][:, :3, 3], axis=1)
    off = np.flatnonzero(errors > 0.5)

    keyframe_truth = keyframe_ground_truth(extended, origin)
    sessions = extended.keyframe_sessions
    loops = {"within sessions": [], "between sessions": []}
    for loop in read_map_graph(extended).loops:
        if loop.accepted:
            kind = "between sessions" if sessions[loop.query] != sessions[loop.match] else "within sessions"
            loops[kind].append(is_true_loop(keyframe_truth, (loop.match, loop.query, loop.match_T_query)))

    command = f".venv/bin/python tools/bench_multisession.py --route {args.route} --frames {args.frames}"
    lines = [
        f"Multi-session map, simulated {args.route} frames {args.frames} (hdl64), `{command}`; {load_average()}",
        "",
        "| session | ATE, single-session map | ATE in the extended map, own alignment | ... one alignment for all |",
        "|---|---|---|---|",
        *(f"| {k} | {single[k]:.3f} m | {alone[k]:.3f} m | {joint[k]:.3f} m |" for k in (0, 1)),
        "",
        f"Session 1 frames within 0.5 m of the truth in the extended map (one alignment for all): "
        f"{100 * np.mean(errors <= 0.5):.1f} % (max {errors.max():.2f} m"
        + (f"; the frames over 0.5 m lie in {off.min()}..{off.max()})." if len(off) else ")."),
        "",
        "| accepted loops in the extended map | count | false (> 0.5 m / 2 deg) |",
        "|---|---|---|",
        *(f"| {kind} | {len(flags)} | {len(flags) - sum(flags)} |" for kind, flags in loops.items()),
        "",
        "Runs: " + "; ".join(runs),
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    (OUTPUT / "bench_multisession.md").write_text(text)


if __name__ == "__main__":
    main()
