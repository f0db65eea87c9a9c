"""The ``report.md`` (+ PNG figures) that each ``map``, ``relocalize`` and ``demo`` run writes.

Figures are drawn by ``slam.report``; this module only decides what a reader of each run wants to see.
Reports sit next to the results and are not part of a prior map's checksummed content.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from slam.metrics import tracking_errors
from slam.report import plot_error_histograms, plot_status_timeline, plot_trajectories, write_report
from slam.types import inv

STATUS_LEVELS = ["searching", "lost", "converged", "tracking"]


def _anchored(poses: np.ndarray) -> np.ndarray:
    return inv(poses[0]) @ poses


def mapping_figures(folder: Path, result, gt_poses: np.ndarray | None, prefix: str = "") -> list:
    """Top view (ground truth aligned onto the optimized trajectory) with accepted/rejected loops."""
    folder = Path(folder).absolute()  # write_report resolves relative figure paths against the folder itself
    trajectories = {"KISS-ICP odometry": result.odometry_poses, "optimized (LocNet loops)": result.poses}
    if gt_poses is not None:
        trajectories = {"ground truth": _anchored(gt_poses), **trajectories}
    by_id = {kf.id: kf.pose for kf in result.keyframes}
    loops = [
        (by_id[loop.query][:3, 3], by_id[loop.match][:3, 3], loop.accepted)
        for loop in result.loops
        if loop.query in by_id and loop.match in by_id
    ]
    figure = plot_trajectories(
        Path(folder) / f"{prefix}trajectory.png", trajectories, loops=loops,
        keyframes=np.stack([kf.pose for kf in result.keyframes]), title="Mapping: trajectories and loop closures (top view)",
    )  # fmt: skip
    return [figure]


def mapping_rows(result) -> list[dict]:
    row = {
        "frames": result.frames,
        "keyframes": len(result.keyframes),
        "loops proposed": result.loops_proposed,
        "loops accepted": result.loops_accepted,
        "Hz": round(result.hz, 1),
    }
    if result.metrics:
        row["ATE SLAM (m)"] = round(result.metrics["ate_m"], 3)
        row["ATE odometry (m)"] = round(result.metrics["ate_odometry_m"], 3)
    return [row]


def mapping_warnings(result) -> list[str]:
    """The frames the run went on past (skipped, featureless, dropped, odometry jumps): where to look first."""
    return ["## Warnings\n\n" + "\n".join(f"- {warning}" for warning in result.warnings)] if result.warnings else []


def write_mapping_report(folder: Path, result, gt_poses: np.ndarray | None) -> Path:
    blocks = [mapping_rows(result), *mapping_warnings(result), *mapping_figures(folder, result, gt_poses)]
    return write_report(folder, "Mapping report", blocks)


def reloc_errors(result) -> tuple[np.ndarray, np.ndarray] | None:
    """Position (m) and heading (deg) error per frame against the map-frame ground truth, if known."""
    if result.gt_poses is None:
        return None
    return tracking_errors(result.gt_poses, result.poses)


def reloc_figures(folder: Path, result, prefix: str = "") -> list:
    folder = Path(folder).absolute()  # write_report resolves relative figure paths against the folder itself
    errors = reloc_errors(result)
    figures = [plot_status_timeline(folder / f"{prefix}status.png", result.travelled, result.statuses, STATUS_LEVELS,
                                    None if errors is None else errors[0])]  # fmt: skip
    tracked = np.isin(result.statuses, ["converged", "tracking"])
    if errors is not None and tracked.any():
        figures.append(plot_error_histograms(folder / f"{prefix}tracking_errors.png", errors[0][tracked], errors[1][tracked],
                                             title="Tracking errors after convergence (cf. the paper's Fig. 7)"))  # fmt: skip
    return figures


def reloc_row(result) -> dict:
    s = result.summary
    row = {"frames": s["frames"], "verdict": s["verdict"].split(" (")[0]}
    if "distance_to_convergence_m" in s:
        row["converged after (m)"] = round(s["distance_to_convergence_m"], 1)
    row["tracking share"] = f"{100 * s['tracking_share']:.0f} %"
    if "tracking_median_error_m" in s:
        row["median error (m / heading deg)"] = (
            f"{s['tracking_median_error_m']:.3f} / {s['tracking_median_heading_error_deg']:.2f}"
        )
        row["< 0.1 m & 0.2 deg"] = f"{100 * s['tracking_share_below_0.1m_0.2deg']:.0f} %"
    if "map_consistent_median_error_m" in s:  # truth through the nearest map keyframe: the map's own drift removed
        row["median error vs map (m / heading deg)"] = (
            f"{s['map_consistent_median_error_m']:.3f} / {s['map_consistent_median_heading_error_deg']:.2f}"
        )
        row["vs map < 0.1 m & 0.2 deg"] = f"{100 * s['map_consistent_share_below_0.1m_0.2deg']:.0f} %"
    row["MCL ms/frame"] = round(s["mcl_ms_per_frame"], 2) if np.isfinite(s["mcl_ms_per_frame"]) else "-"
    return row


def write_reloc_report(folder: Path, result) -> Path:
    return write_report(folder, "Relocalization report", [[reloc_row(result)], *reloc_figures(folder, result)])


def reloc_rows(runs: list[tuple[int, object]]) -> list[dict]:
    return [{"start (route pose)": start, **reloc_row(result)} for start, result in runs]


def write_demo_report(
    out: Path, map_result, reloc_runs, gt_poses, sensor: str, step: int, seconds: dict, rrd: bool
) -> Path:
    out = Path(out)
    figures_dir = out / "figures"
    figures_dir.mkdir(parents=True, exist_ok=True)
    blocks: list = [
        f"Simulated {sensor} scans of the built-in town (every {step}. pose of the route). Session 0 was mapped; "
        "session 1 (moved and removed parked cars, new objects, pedestrians and vehicles, a shifted driving line) "
        "was relocalized from several start points along the route without an initial pose.",
        "## Mapping (session 0)",
        mapping_rows(map_result),
        *mapping_figures(figures_dir, map_result, gt_poses),
        "## Relocalization (session 1 in the session-0 map)",
        "Errors against the ground truth include the map's own drift (see its ATE above); errors *vs map* express "
        "the truth through the nearest map keyframe, which is what matters for localizing within the map.",
        reloc_rows(reloc_runs),
    ]
    for start, result in reloc_runs:
        blocks += [
            f"### Start at route pose {start}",
            *reloc_figures(figures_dir, result, prefix=f"reloc_{start:04d}_"),
        ]
    blocks += ["## Time", [{k: f"{v:.0f} s" for k, v in seconds.items()}]]
    if rrd:
        blocks.append("Recordings: `map.rrd`, `relocalize.rrd` (open with `rerun map.rrd`).")
    return write_report(out, "locnet-slam demo", blocks)
