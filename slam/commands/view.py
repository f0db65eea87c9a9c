"""``locnet-slam view MAP``: a saved prior map in the rerun viewer, or written to a .rrd file."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import typer
from rich.progress import Progress
from rich.table import Table

from slam.commands.common import ConfigOption, ProgressBar, SetOption, console, fail, make_config, run_guarded
from slam.types import transform_points
from slam.viz import Visualizer, make_visualizer, parse_spec

if TYPE_CHECKING:
    from slam.map_io import PriorMap

EPILOG = """
Examples:

  locnet-slam view maps/k00    (spawns the viewer; without a display writes maps/k00/view.rrd)

  locnet-slam view maps/k00 --rerun save:k00.rrd    (then: rerun k00.rrd)

  locnet-slam view maps/k00 --rerun connect:10.0.0.5:9876 --set viz.map_voxel=0.5
"""


def default_spec(map_path: Path) -> str:
    """Spawn a viewer where there is a display; otherwise write MAP/view.rrd (headless machines)."""
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return "spawn"
    return f"save:{map_path / 'view.rrd'}"


def rejected_loops(prior: PriorMap) -> list[dict]:
    from slam.map_io import _read_loops  # the map format's libraries (Open3D) load with the command

    path = prior.path / "loops_rejected.csv"
    return _read_loops(path) if path.is_file() else []


def log_prior_map(viz: Visualizer, prior: PriorMap, rejected: list[dict], progress: Progress | None = None) -> dict:
    """The whole map at its first keyframe (cloud, trajectories, loops; a multi-session map's sessions each in its
    own colour), then each keyframe's pose and submap."""
    from slam.map_io import MapError

    row_of = {int(kf_id): row for row, kf_id in enumerate(prior.keyframe_ids)}
    poses = prior.keyframe_poses
    viz.set_frame(int(prior.keyframe_frames[0]), float(prior.keyframe_stamps[0]))
    viz.log_map_cloud(prior.map_cloud)
    if len(prior.sessions) == 1:
        viz.log_trajectory("optimized", prior.frame_poses)
        viz.log_keyframes(poses)
    else:
        for k in range(len(prior.sessions)):
            viz.log_session(k, prior.session_poses(k), poses[prior.keyframe_sessions == k])
    loops = prior.loops + rejected
    pairs = [(row_of.get(loop["query_keyframe"]), row_of.get(loop["match_keyframe"])) for loop in loops]
    if any(None in pair for pair in pairs):
        raise MapError(f"{prior.path}: a loop names a keyframe id the map does not hold")
    query, match = (np.array([poses[pair[side], :3, 3] for pair in pairs]).reshape(-1, 3) for side in (0, 1))
    viz.log_loops(query, match, np.arange(len(loops)) < len(prior.loops))
    regions = prior.manifest.get("changes", {}).get("regions", [])
    if regions:
        viz.log_changes(
            *(np.array([r[key] for r in regions]) for key in ("centre", "extent", "points_added", "points_removed"))
        )

    task = progress.add_task("keyframes", total=len(prior)) if progress else None
    for row in range(len(prior)):
        viz.set_frame(int(prior.keyframe_frames[row]), float(prior.keyframe_stamps[row]))
        viz.log_pose("keyframe", poses[row])
        viz.log_scan(transform_points(poses[row], prior.submap(row)))
        if progress:
            progress.advance(task)
    return {
        "sessions": len(prior.sessions),
        "keyframes": len(prior),
        "frames": len(prior.frame_poses),
        "loops accepted": len(prior.loops),
        "loops rejected": len(rejected),
        "map points": len(prior.map_cloud),
        **({"changed regions": len(regions)} if "changes" in prior.manifest else {}),
    }


def view_map(map_path: Path, spec: str, config) -> dict:
    from slam.map_io import load_prior_map

    prior = load_prior_map(map_path)
    with (
        make_visualizer(spec, app_id="locnet-slam-view", config=config.viz) as viz,
        ProgressBar() as progress,
    ):
        return log_prior_map(viz, prior, rejected_loops(prior), progress)


def command(
    map_path: Path = typer.Argument(..., metavar="MAP", help="A prior map folder written by `locnet-slam map`."),
    rerun: str | None = typer.Option(
        None,
        "--rerun",
        help="spawn | save:PATH.rrd | connect[:HOST:PORT] (default: spawn, or MAP/view.rrd without a display).",
    ),
    config: Path | None = ConfigOption,
    sets: list[str] | None = SetOption,
) -> None:
    """Open a saved prior map (keyframe trajectory, loops, map cloud, keyframe submaps) in rerun, or write a .rrd."""
    pipeline_config = make_config(config, sets)
    spec = rerun or default_spec(map_path)
    try:
        sink, target = parse_spec(spec)
    except ValueError as exc:
        fail(str(exc))
    if sink == "off":
        fail("--rerun off shows nothing; use spawn, save:PATH.rrd or connect")
    counts = run_guarded(view_map, map_path, spec, pipeline_config)
    table = Table(title=f"view {map_path}", show_header=False)
    for name, value in counts.items():
        table.add_row(name, str(value))
    if sink == "save":
        size = Path(target).stat().st_size
        table.add_row("recording", f"{target} ({size / 1e6:.1f} MB); open it with: rerun {target}")
    else:
        table.add_row("sent to", "spawned viewer" if sink == "spawn" else (target or "default viewer address"))
    console.print(table)
