"""``locnet-slam simulate``: a simulated drive log (KITTI layout) along a built-in or KITTI route."""

from __future__ import annotations

import time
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
from slam.config import save_config
from slam.datasets.base import FrameRange
from slam.types import transform_points
from slam.viz import make_visualizer

EPILOG = """
Examples:

  locnet-slam simulate --route town --out logs/town_s0

  locnet-slam simulate --route kitti00 --sensor hdl64 --session 1 --out logs/k00s1 --frames 0:500

  locnet-slam simulate --route procedural:7 --sensor vlp16 --out train/p7 --rerun spawn

  locnet-slam simulate --route kitti00 --world heldout --out eval/k00_heldout   (evaluation only)
"""


def command(
    out: Path = typer.Option(
        ..., "--out", "-o", help="Output folder (KITTI layout: sequences/00, poses/00.txt, sim.json)."
    ),
    route: str | None = typer.Option(
        None, "--route", help="town | procedural:SEED | kitti00/02/05/06/08 | a KITTI/TUM trajectory file."
    ),
    world: str | None = typer.Option(
        None, "--world", help="World family: town (training, default) | heldout (evaluation only: never train on it)."
    ),
    sensor: str | None = typer.Option(None, "--sensor", help="hdl64 | hdl64-5hz | vlp16 | os1-128"),
    session: int | None = typer.Option(None, "--session", help="0: mapping drive; k > 0: a later drive with changes."),
    seed: int | None = typer.Option(None, "--seed", help="World seed (the same seed gives the same world)."),
    frames: str | None = FramesOption,
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing output folder."),
    rerun: str = RerunOption,
    config_path: Path | None = ConfigOption,
    sets: list[str] | None = SetOption,
) -> None:
    """Simulate LiDAR scans along a route in a procedural world (town or held-out family), written as KITTI."""
    from slam.sim.routes import load_route  # the simulator's libraries (Open3D, SciPy) load with the command
    from slam.sim.simulate import simulate_drive

    config = make_config(config_path, sets)
    for field, value in (("route", route), ("world", world), ("sensor", sensor), ("session", session), ("seed", seed)):
        if value is not None:
            try:
                setattr(config.sim, field, value)
            except ValueError as exc:
                fail(f"--{field}: {exc.errors()[0]['msg'] if hasattr(exc, 'errors') else exc}")
    sim = config.sim
    try:
        selection = FrameRange.parse(frames)
        loaded = run_guarded(load_route, sim.route, sim.frame_spacing)
        total = len(selection.indices(len(loaded)))
    except ValueError as exc:
        fail(str(exc))
    if out.exists() and not overwrite:
        fail(f"{out}: already exists (pass --overwrite to replace it)")
    viz = make_visualizer(rerun, app_id="locnet-slam simulate", config=config.viz)
    counts: list[int] = []
    trajectory: list[np.ndarray] = []

    with ProgressBar() as bar:
        task = bar.add_task("simulating", total=total)

        def on_scan(index: int, frame, world_T_lidar: np.ndarray) -> None:
            counts.append(len(frame))
            trajectory.append(world_T_lidar)
            viz.set_frame(index, frame.stamp)
            viz.log_pose("sim/lidar", world_T_lidar)
            if index % config.viz.scan_every == 0:
                viz.log_scan(transform_points(world_T_lidar, frame.points), frame.ring)
            bar.advance(task)

        started = time.perf_counter()
        try:
            written = run_guarded(
                simulate_drive, sim.route, sim.sensor, sim.session, out, selection, sim.seed, progress=False,
                overwrite=overwrite, lateral_offset=sim.lateral_offset, frame_spacing=sim.frame_spacing, on_scan=on_scan,
                world=sim.world,
            )  # fmt: skip
        except ValueError as exc:
            fail(str(exc))
        elapsed = time.perf_counter() - started
    if trajectory:
        viz.log_trajectory("sim/ground_truth", np.stack(trajectory))
    viz.close()
    save_config(config, written)

    table = Table(title=f"simulated {written}", show_header=False)
    table.add_row(
        "route", f"{sim.route} ({loaded.length:.0f} m, {len(loaded)} poses), session {sim.session}, seed {sim.seed}"
    )
    table.add_row("world", sim.world)
    table.add_row("sensor", sim.sensor)
    table.add_row("frames", str(len(counts)))
    table.add_row("points per scan", f"min {min(counts)} / mean {int(np.mean(counts))} / max {max(counts)}")
    table.add_row("scans/s", f"{len(counts) / elapsed:.1f} (incl. world building and writing)")
    console.print(table)
