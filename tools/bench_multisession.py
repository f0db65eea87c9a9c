"""Multi-session benchmark: simulated KITTI 00, frames 2240:3440 (a stretch around a revisit, as in
tools/bench_mapping.py). Session 0 is mapped, then extended with session 1, then with session 2 (the simulator's
later drives of the route: beside the route, with a changed world; ``map --prior``). Each session is also mapped on
its own. Then session 3 is relocalized in the 1-session map and in the 3-session map from the same cold starts.

Per session it prints the ATE RMSE of its single-session map (aligned to its truth by SE(3), as the mapping
benchmark) and of the same session in each extended map, there both aligned on its own and with ONE SE(3)
alignment of every session's poses to their truths together (a session placed wrongly in the map cannot hide
behind an alignment of its own). Then the share of session 1's frames within 0.5 m of the truth (under that joint
alignment), and the accepted loops of each extended map, within and between sessions, with the false ones
(ground-truth relative-pose error over 0.5 m or 2 deg), and how alike the sessions' errors are (their correlation
and the stretch where they err most: an error every drive shares is one a joint graph cannot average away).
Relocalization: ``RelocalizationPipeline`` (what
``locnet-slam relocalize`` runs) from each start, success within 20 m and the median distance to convergence as
in tools/bench_reloc.py; each map's runs go in a fresh process, whose peak RSS (map loading included) is reported.

Merge: session 0's log mapped as two halves of its frames (``map --frames``), which share only the stretch where
the drive returns to places of the first half, then ``merge`` of the two; and ``merge`` of the first half with the
map of another town (``--other-town``), which must say "no overlap found". These run the ``locnet-slam`` command
line in child processes.

Logs are simulated once into tools/output/bench_logs (gitignored; ``slam.benchmarks.harness``), the maps go to
tools/output/bench_logs/bench_multisession_maps/ROUTE_FRAMES_METHOD (``--reuse-maps``: the maps already there, no
mapping run); the table goes to tools/output/bench_multisession.md. The fingerprint is the product's default.
``--world heldout`` runs it all in the held-out world family, which no training or tuning run sees (the README's
figures; its maps and tables carry ``_heldout`` in their names).

    .venv/bin/python tools/bench_multisession.py --world heldout
"""

from __future__ import annotations

import argparse
import multiprocessing
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from slam.benchmarks.harness import (
    FAMILIES,
    is_true_loop,
    load_average,
    peak_rss,
    peak_rss_mib,
    read_into_page_cache,
    relocalize_starts,
    relocalized,
    simulated_log,
)
from slam.config import load_config
from slam.datasets import open_drive_log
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
SESSIONS = 3  # mapped sessions; session SESSIONS is relocalized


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


def error_vectors(truth: np.ndarray, estimate: np.ndarray) -> np.ndarray:
    """(N, 3) position errors after the SE(3) alignment of ``estimate`` to ``truth``, in the true sensor's axes
    (forward, left, up)."""
    aligned = align_se3(truth, estimate) @ estimate
    return np.einsum("nji,nj->ni", truth[:, :3, :3], aligned[:, :3, 3] - truth[:, :3, 3])


def shared_error_line(alone: list[np.ndarray], joined: list[np.ndarray], stretch: int = 100) -> str:
    """How alike the sessions' errors are: the correlation of their single-session maps' error vectors frame by
    frame, and the mean error vector of each session in the stretch of frames where they err most, alone and in
    the joint map. Errors the drives share (same streets, same sensor) are what a joint graph cannot average away."""
    pairs = [(i, j) for i in range(len(alone)) for j in range(i + 1, len(alone))]
    correlation = [
        float(np.sum(alone[i] * alone[j]) / np.sqrt(np.sum(alone[i] ** 2) * np.sum(alone[j] ** 2))) for i, j in pairs
    ]
    frames = min(len(e) for e in alone + joined)
    starts = range(0, frames - stretch + 1, stretch)
    worst = max(starts, key=lambda s: sum(np.linalg.norm(e[s : s + stretch], axis=1).mean() for e in alone))

    def means(errors: list[np.ndarray]) -> str:
        return " / ".join(
            "(" + ", ".join(f"{v:+.3f}" for v in e[worst : worst + stretch].mean(axis=0)) + ")" for e in errors
        )

    return (
        "Correlation of the sessions' error vectors frame by frame, single-session maps: "
        + ", ".join(f"s{i}-s{j} {c:.2f}" for (i, j), c in zip(pairs, correlation))
        + f". Where they err most (frames {worst}:{worst + stretch}), mean error (forward, left, up; m), session by "
        f"session: alone {means(alone)}; in the {len(joined)}-session map {means(joined)}."
    )


def session_figures(path: Path, single: list[float]) -> tuple[list[str], np.ndarray, dict, list[np.ndarray]]:
    """Table rows of each session's ATE in the map at ``path``, session 1's frame errors (one alignment for all),
    the accepted loops within and between sessions (true or not), and each session's error vectors (own
    alignment)."""
    joined = load_prior_map(path)
    sessions = range(len(joined.sessions))
    origin = first_pose(joined)
    truths = [session_ground_truth(joined.manifest, k, origin) for k in sessions]
    estimates = [joined.session_poses(k) for k in sessions]
    alone = [absolute_trajectory_error(t, e).rmse for t, e in zip(truths, estimates)]
    alignment = align_se3(np.concatenate(truths), np.concatenate(estimates))
    joint = [absolute_trajectory_error(t, alignment @ e, align=False).rmse for t, e in zip(truths, estimates)]
    rows = [f"| {path.name} | {k} | {single[k]:.3f} m | {alone[k]:.3f} m | {joint[k]:.3f} m |" for k in sessions]
    errors = np.linalg.norm((alignment @ estimates[1])[:, :3, 3] - truths[1][:, :3, 3], axis=1)
    keyframe_truth = keyframe_ground_truth(joined, origin)
    loops = {"within sessions": [], "between sessions": []}
    for loop in read_map_graph(joined).loops:
        if loop.accepted:
            between = joined.keyframe_sessions[loop.query] != joined.keyframe_sessions[loop.match]
            loops["between sessions" if between else "within sessions"].append(
                is_true_loop(keyframe_truth, (loop.match, loop.query, loop.match_T_query))
            )
    return rows, errors, loops, [error_vectors(t, e) for t, e in zip(truths, estimates)]


def relocalize_in(map_path: Path, log_path: Path, starts: np.ndarray, count: int) -> tuple[list[dict], float, float]:
    """In a fresh process: relocalization summaries of every start, wall seconds, and the process's peak RSS (MiB)."""
    config = load_config()
    prior = load_prior_map(map_path)
    fingerprinter = load_fingerprinter(prior.fingerprint_method, None, config)
    summaries, seconds = relocalize_starts(open_drive_log(log_path), prior, config, fingerprinter, starts, count)
    return summaries, seconds, peak_rss_mib()


def reloc_row(name: str, summaries: list[dict], seconds: float, rss: float) -> str:
    done = [s for s in summaries if s["localized"]]
    success = np.mean([relocalized(s) and s["distance_to_convergence_m"] <= 20.0 for s in summaries])
    distance = np.median([s["distance_to_convergence_m"] for s in done]) if done else np.nan
    return f"| {name} | {len(done)}/{len(summaries)} | {100 * success:.0f} % | {distance:.1f} m | {rss:.0f} MiB | {seconds:.0f} s |"


MERGE_TABLE = ["| maps merged | result | inter-session loops | false (> 0.5 m / 2 deg) |", "|---|---|---|---|"]


def merge_heading(args, method: str) -> str:
    return (
        f"Merging maps, simulated scans on the real KITTI {args.route[5:]} trajectory ({FAMILIES[args.world]} world "
        f"family), frames {args.frames} (hdl64, {method} fingerprints), `.venv/bin/python tools/bench_multisession.py "
        f"--world {args.world} --merge-only`; {load_average()} at "
        "the end. Halves: `locnet-slam map LOG --frames ...`, then `locnet-slam merge A B` (no known relative pose)."
    )


def cli(*args: str) -> subprocess.CompletedProcess:
    """``locnet-slam ARGS`` in a child process (the product's command line), output captured."""
    return subprocess.run([sys.executable, "-m", "slam.cli", *args], capture_output=True, text=True)


def merge_rows(log, other_log, other_town: str, maps: Path, reuse: bool) -> list[str]:
    """Rows of the merge table: the two halves of ``log`` mapped and merged, and the first half merged with the map
    of ``other_log`` (another town)."""
    half = len(log) // 2
    halves = {"first half": (maps / "half0", f"0:{half}"), "second half": (maps / "half1", f"{half}:{len(log)}")}
    other = maps / "other_town"
    jobs = [(folder, log.path, frames) for folder, frames in halves.values()] + [(other, other_log.path, "0:")]
    for folder, path, frames in jobs:
        if not (reuse and (folder / "manifest.json").is_file()):
            done = cli("map", str(path), "--frames", frames, "--out", str(folder), "--overwrite")
            if done.returncode != 0:
                raise RuntimeError(f"map {path} --frames {frames} failed:\n{done.stdout}\n{done.stderr}")
    merged, refused = maps / "halves_merged", maps / "merged_with_other_town"
    done = cli("merge", str(maps / "half0"), str(maps / "half1"), "--out", str(merged), "--overwrite")
    rows = []
    if done.returncode != 0:
        rows.append(
            f"| halves {halves['first half'][1]} + {halves['second half'][1]} | refused: {done.stdout[-300:]!r} | - | - |"
        )
    else:
        joined = load_prior_map(merged)
        keyframe_truth = keyframe_ground_truth(joined, first_pose(joined))
        between = [
            is_true_loop(keyframe_truth, (loop.match, loop.query, loop.match_T_query))
            for loop in read_map_graph(joined).loops
            if loop.accepted and joined.keyframe_sessions[loop.query] != joined.keyframe_sessions[loop.match]
        ]
        rows.append(
            f"| halves {halves['first half'][1]} + {halves['second half'][1]} of session 0 | one map of "
            f"{len(joined.sessions)} sessions, {len(joined)} keyframes | {len(between)} | {len(between) - sum(between)} |"
        )
    done = cli("merge", str(maps / "half0"), str(other), "--out", str(refused), "--overwrite")
    said = " ".join((done.stdout + done.stderr).split())
    verdict = "no overlap found" if "no overlap found" in said else said[-200:]
    rows.append(
        f"| first half + another town ({other_town}) | exit {done.returncode}: {verdict}; "
        f"{'nothing written' if not refused.exists() else 'a map was written'} | - | - |"
    )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--route", default="kitti00")
    parser.add_argument("--frames", default="2240:3440")
    parser.add_argument("--starts", type=int, default=20, help="relocalization starts of session 3")
    parser.add_argument("--start-frames", type=int, default=60, help="frames per relocalization start")
    parser.add_argument(
        "--world", default="town", choices=list(FAMILIES),
        help="world family: town (training, the default) or heldout (evaluation only)",
    )  # fmt: skip
    parser.add_argument("--other-town", default="procedural:11", help="route of the other town (merge refusal)")
    parser.add_argument("--other-frames", default="0:300")
    parser.add_argument("--reuse-maps", action="store_true", help="figures from the maps already written")
    parser.add_argument(
        "--merge-only", action="store_true",
        help="only the merge part, its table to tools/output/bench_multisession_merge.md",
    )  # fmt: skip
    args = parser.parse_args()
    config = load_config()
    fingerprinter = load_fingerprinter(config.map.fingerprint_method, config.map.weights, config)
    selection = args.frames.replace(":", "-")
    family = "" if args.world == "town" else f"_{args.world}"  # the training family's files keep their names
    maps = LOGS / "bench_multisession_maps" / f"{args.route}{family}_{selection}_{fingerprinter.method}"
    if args.merge_only:
        log = simulated_log(LOGS, args.route, args.frames, config, world=args.world)
        other_log = simulated_log(LOGS, args.other_town, args.other_frames, config, world=args.world)
        merges = merge_rows(log, other_log, args.other_town, maps, args.reuse_maps)
        text = "\n".join([merge_heading(args, fingerprinter.method), "", *MERGE_TABLE, *merges]) + "\n"
        print(text)
        (OUTPUT / f"bench_multisession_merge{family}.md").write_text(text)
        return
    logs = [
        simulated_log(LOGS, args.route, args.frames, config, session=k, world=args.world) for k in range(SESSIONS + 1)
    ]
    print(load_average(), flush=True)
    runs = [map_log(logs[k], config, fingerprinter, maps / f"s{k}", args.reuse_maps) for k in range(SESSIONS)]
    chain = [maps / "s0"]
    for k in range(1, SESSIONS):
        chain.append(maps / "+".join(f"s{j}" for j in range(k + 1)))
        runs.append(map_log(logs[k], config, fingerprinter, chain[-1], args.reuse_maps, chain[-2]))
    print("\n".join(runs), flush=True)

    alone = [
        (inv(log.gt_poses[0]) @ log.gt_poses, load_prior_map(maps / f"s{k}").frame_poses)
        for k, log in enumerate(logs[:SESSIONS])
    ]
    single = [absolute_trajectory_error(truth, estimate).rmse for truth, estimate in alone]
    rows, loop_rows, within, joined_errors = [], [], [], []
    for path in chain[1:]:
        session_rows, errors, loops, session_errors = session_figures(path, single)
        joined_errors.append(session_errors)
        rows += session_rows
        within.append(f"{path.name}: {100 * np.mean(errors <= 0.5):.1f} % (max {errors.max():.2f} m)")
        loop_rows += [
            f"| {path.name} | {kind} | {len(flags)} | {len(flags) - sum(flags)} |" for kind, flags in loops.items()
        ]

    query = logs[SESSIONS]
    starts = np.random.default_rng(0).integers(0, max(len(query) - args.start_frames, 1), args.starts)
    reloc_rows = []
    for path in (chain[0], chain[-1]):
        # a fresh process per map: its peak RSS is this map's relocalization alone
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
            result = pool.submit(relocalize_in, path, query.path, starts, args.start_frames).result()
        reloc_rows.append(reloc_row(f"{path.name} ({len(load_prior_map(path).sessions)} session(s))", *result))
        print(reloc_rows[-1], flush=True)

    other_log = simulated_log(LOGS, args.other_town, args.other_frames, config, world=args.world)
    merges = merge_rows(logs[0], other_log, args.other_town, maps, args.reuse_maps)
    print("\n".join(merges), flush=True)

    command = (
        f".venv/bin/python tools/bench_multisession.py --world {args.world} --route {args.route} --frames {args.frames}"
    )
    lines = [
        f"Multi-session maps, simulated scans on the real KITTI {args.route[5:]} trajectory ({FAMILIES[args.world]} "
        f"world family), frames {args.frames} "
        f"(hdl64, {fingerprinter.method} fingerprints), `{command}`; {load_average()} at the end",
        "",
        "| map | session | ATE, single-session map | ATE in this map, own alignment | ... one alignment for all |",
        "|---|---|---|---|---|",
        *rows,
        "",
        "Session 1 frames within 0.5 m of the truth (one alignment for all): " + "; ".join(within) + ".",
        "",
        shared_error_line([error_vectors(*pair) for pair in alone], joined_errors[-1]),  # the map of every session
        "",
        "| map | accepted loops | count | false (> 0.5 m / 2 deg) |",
        "|---|---|---|---|",
        *loop_rows,
        "",
        f"Session {SESSIONS} relocalized from {args.starts} cold starts of {args.start_frames} frames (the same in "
        "both maps), each map in a fresh process:",
        "",
        "| map | converged | success within 20 m | median distance to convergence | peak RSS | wall |",
        "|---|---|---|---|---|---|",
        *reloc_rows,
        "",
        "Merge (`locnet-slam map --frames`, then `locnet-slam merge`, no known relative pose):",
        "",
        *MERGE_TABLE,
        *merges,
        "",
        "Runs: " + "; ".join(runs),
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    (OUTPUT / f"bench_multisession{family}.md").write_text(text)


if __name__ == "__main__":
    main()
