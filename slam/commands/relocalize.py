"""``locnet-slam relocalize DATA --map MAP --out DIR``: global localization in a prior map, then tracking."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer
from rich.table import Table

from slam.commands.common import (
    ConfigOption,
    FramesOption,
    ProgressBar,
    RerunOption,
    SetOption,
    console,
    fail,
    make_config,
    run_guarded,
)
from slam.datasets.base import FrameRange, SubsetLog

EPILOG = """
Examples:

  locnet-slam relocalize logs/k00s1 --map maps/k00 --out reloc/k00s1

  locnet-slam relocalize logs/k00s1 --map maps/k00 --out reloc/k00s1 --frames 1200:1500 --set reloc.top_k=1 --rerun spawn
"""


def map_weights(prior_map, config) -> Path | None:
    """The weights to fingerprint with: --set map.weights=... if given, else those the map was built with."""
    if config.map.weights is not None:
        return config.map.weights
    recorded = prior_map.manifest.get("config", {}).get("map", {}).get("weights")
    return None if recorded is None else Path(recorded)


def summary_table(summary: dict, out: Path) -> Table:
    table = Table(title=f"relocalization -> {out}", show_header=False)
    table.add_row("frames", str(summary["frames"]))
    table.add_row("result", summary["verdict"])
    if summary["localized"]:
        table.add_row(
            "to convergence",
            f"{summary['distance_to_convergence_m']:.1f} m, {summary['time_to_convergence_s']:.1f} s (frame {summary['convergence_frame']})",
        )
    table.add_row("tracking share", f"{100 * summary['tracking_share']:.1f} % of frames")
    table.add_row("lost", str(summary["lost"]))
    if "tracking_median_error_m" in summary:
        table.add_row(
            "error vs ground truth (tracked)",
            f"median {summary['tracking_median_error_m']:.3f} m / {summary['tracking_median_heading_error_deg']:.3f} deg heading; "
            f"{100 * summary['tracking_share_below_0.1m_0.2deg']:.1f} % below 0.1 m & 0.2 deg",
        )
    if "map_consistent_median_error_m" in summary:
        table.add_row(
            "error vs map-consistent truth",
            f"median {summary['map_consistent_median_error_m']:.3f} m / {summary['map_consistent_median_heading_error_deg']:.3f} deg heading; "
            f"{100 * summary['map_consistent_share_below_0.1m_0.2deg']:.1f} % below 0.1 m & 0.2 deg",
        )
    if not summary.get("gt"):
        table.add_row("error vs ground truth", "no ground truth in the map frame for this log")
    table.add_row("MCL update", f"{summary['mcl_ms_per_frame']:.2f} ms/frame")
    table.add_row(
        "fingerprint distance",
        f"median {summary['median_fingerprint_distance']:.3f} (plausible below {summary['plausible_fingerprint_distance']:.3f})",
    )
    return table


def command(
    data: Path = typer.Argument(..., help="The new session's drive log (KITTI sequence, folder of scans, bag)."),
    map_path: Path = typer.Option(..., "--map", "-m", help="Prior map folder written by `locnet-slam map`."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder (poses, status.csv, summary.json, config.yaml)."),
    frames: str | None = FramesOption,
    config: Path | None = ConfigOption,
    sets: list[str] | None = SetOption,
    rerun: str = RerunOption,
) -> None:
    """Localize a new drive in a prior map: MCL on LocNet matches, ICP refinement, then tracking."""
    from slam.datasets import open_drive_log
    from slam.fingerprints import load_fingerprinter
    from slam.map_io import load_prior_map
    from slam.relocalization.pipeline import RelocalizationPipeline
    from slam.viz import make_visualizer

    cfg = make_config(config, sets)
    prior_map = run_guarded(load_prior_map, map_path)
    try:
        fingerprinter = load_fingerprinter(prior_map.fingerprint_method, map_weights(prior_map, cfg), cfg)
    except (FileNotFoundError, ValueError) as exc:
        fail(f"{map_path}: cannot load the map's fingerprinter ({prior_map.fingerprint_method}): {exc}")
    log = run_guarded(open_drive_log, data, cfg.data)
    if frames:
        try:
            log = SubsetLog(log, FrameRange.parse(frames).indices(len(log)))
        except ValueError as exc:
            fail(str(exc))
    visualizer = make_visualizer(rerun if rerun != "off" else cfg.viz.rerun)
    with ProgressBar() as progress:
        task = progress.add_task("relocalizing", total=len(log))
        pipeline = run_guarded(
            RelocalizationPipeline, log, prior_map, cfg, fingerprinter, visualizer, out,
            lambda done, total: progress.update(task, completed=done),
        )  # fmt: skip
        result = run_guarded(pipeline.run)
    visualizer.close()
    console.print(summary_table(result.summary, out))
    from slam.run_reports import write_reloc_report

    console.print(f"report: {write_reloc_report(out, result)}")
    if not result.localized:
        console.print(
            "[yellow]cannot localize:[/] the particles never converged"
            + (" and the fingerprint matches stayed implausible (is this drive inside the mapped area?)"
               if np.median(result.fingerprint_distance) > result.summary["plausible_fingerprint_distance"] else "")
        )  # fmt: skip
