"""``locnet-slam demo``: the whole product on the built-in simulated town in a few minutes.

Simulates two sessions of the town (session 1 has moved cars, new objects, pedestrians and a shifted
driving line), maps session 0, relocalizes session 1 from several start points with no initial pose,
then prints a summary table and writes a report (Markdown + PNG figures) and rerun recordings.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import typer
from rich.table import Table

from slam.commands.common import ProgressBar, SetOption, console, fail, make_config, run_guarded
from slam.datasets.base import FrameRange

EPILOG = """
Examples:

  locnet-slam demo                                  # HDL-64, every 2nd frame, ~3-5 min on 2 cores

  locnet-slam demo --sensor vlp16 --step 1 --starts 5 --out demo_vlp16

  locnet-slam demo --rerun spawn                    # watch it live (needs a display and the rerun viewer)
"""


def _simulate(session: int, sensor: str, frames: FrameRange, seed: int, out: Path) -> Path:
    """Simulate part of one town session; reuse an existing log made with the same settings."""
    from slam.sim.routes import load_route
    from slam.sim.simulate import simulate_drive

    stamp = {"route": "town", "sensor": sensor, "session": session, "seed": seed, "frames": str(frames)}
    marker = out / "demo.json"  # what this log was made with, so a rerun can reuse it
    if marker.is_file() and json.loads(marker.read_text()) == stamp:
        console.print(f"reusing simulated log {out}")
        return out
    with ProgressBar() as bar:
        task = bar.add_task(
            f"simulating town session {session} ({frames})", total=len(frames.indices(len(load_route("town"))))
        )
        simulate_drive(
            "town", sensor, session, out, frames=frames, seed=seed, progress=False,
            overwrite=True, on_scan=lambda i, frame, pose: bar.advance(task),
        )  # fmt: skip
    marker.write_text(json.dumps(stamp))
    return out


def _reloc_segments(route_length: int, step: int, frames: int, starts: int) -> list[FrameRange]:
    """Evenly spaced stretches of the route (route pose indices) for the relocalization runs."""
    span = frames * step
    return [
        FrameRange(int(a), int(a) + span, step) for a in np.linspace(0, max(route_length - span, 0), starts).round()
    ]


def command(
    out: Path = typer.Option(
        Path("demo_output"), "--out", "-o", help="Output folder (logs, map, relocalization, report)."
    ),
    sensor: str = typer.Option("hdl64", "--sensor", help="hdl64 | hdl64-5hz | vlp16 | os1-128"),
    step: int = typer.Option(2, "--step", help="Simulate every n-th pose of the route (2: ~2 m between scans)."),
    starts: int = typer.Option(3, "--starts", help="Relocalization runs on session 1, from evenly spaced route poses."),
    reloc_frames: int = typer.Option(60, "--reloc-frames", help="Frames per relocalization run."),
    seed: int = typer.Option(0, "--seed", help="World seed."),
    rerun: str = typer.Option("save", "--rerun", help="save (OUT/*.rrd) | spawn | connect[:ADDR] | off"),
    sets: list[str] = SetOption,
) -> None:
    """Simulate the built-in town, map session 0, relocalize session 1 (no initial pose), write a report."""
    from slam.config import save_config
    from slam.datasets import open_drive_log
    from slam.fingerprints import load_fingerprinter
    from slam.map_io import load_prior_map
    from slam.mapping import MappingPipeline
    from slam.relocalization.pipeline import RelocalizationPipeline
    from slam.sim.routes import load_route
    from slam.viz import make_visualizer

    started = time.perf_counter()
    cfg = make_config(None, sets)
    out.mkdir(parents=True, exist_ok=True)
    save_config(cfg, out)
    viz_spec = lambda name: f"save:{out / name}" if rerun == "save" else rerun  # noqa: E731

    route_length = len(load_route("town"))
    map_log = _simulate(0, sensor, FrameRange(None, None, step), seed, out / "logs" / "town_s0")
    segments = _reloc_segments(route_length, step, reloc_frames, starts)
    reloc_logs = [_simulate(1, sensor, seg, seed, out / "logs" / f"town_s1_from_{seg.start:04d}") for seg in segments]
    seconds = {"simulate": time.perf_counter() - started}

    try:
        fingerprinter = load_fingerprinter(cfg.map.fingerprint_method, cfg.map.weights, cfg)
    except (FileNotFoundError, ValueError) as exc:
        fail(f"cannot load the {cfg.map.fingerprint_method} fingerprinter: {exc}")

    t0 = time.perf_counter()
    log0 = run_guarded(open_drive_log, map_log, cfg.data)
    visualizer = make_visualizer(viz_spec("map.rrd"), app_id="locnet-slam demo map", config=cfg.viz)
    with ProgressBar() as bar:
        task = bar.add_task("mapping session 0", total=len(log0))
        mapping = MappingPipeline(
            log0, cfg, fingerprinter, visualizer, out=out / "map", overwrite=True,
            creation={"command": "locnet-slam demo"}, on_frame=lambda index: bar.advance(task),
        )  # fmt: skip
        map_result = run_guarded(mapping.run)
    visualizer.close()
    seconds["map"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    prior_map = run_guarded(load_prior_map, out / "map")
    reloc_results = []
    visualizer = make_visualizer(viz_spec("relocalize.rrd"), app_id="locnet-slam demo relocalize", config=cfg.viz)
    for segment, log_path in zip(segments, reloc_logs):
        log1 = run_guarded(open_drive_log, log_path, cfg.data)
        with ProgressBar() as bar:
            task = bar.add_task(f"relocalizing session 1 from route pose {segment.start}", total=len(log1))
            pipeline = run_guarded(
                RelocalizationPipeline, log1, prior_map, cfg, fingerprinter, visualizer,
                out / "relocalize" / f"from_{segment.start:04d}", lambda done, total: bar.update(task, completed=done),
            )  # fmt: skip
            reloc_results.append((segment.start, run_guarded(pipeline.run)))
    visualizer.close()
    seconds["relocalize"] = time.perf_counter() - t0

    from slam.run_reports import write_demo_report

    report = write_demo_report(out, map_result, reloc_results, log0.gt_poses, sensor, step, seconds, rerun == "save")
    console.print(_summary_table(map_result, reloc_results, seconds))
    console.print(f"report: {report}")
    if rerun == "save":
        console.print(f"rerun recordings: {out / 'map.rrd'}, {out / 'relocalize.rrd'} (open with `rerun FILE.rrd`)")


def _summary_table(map_result, reloc_results, seconds) -> Table:
    from slam.run_reports import reloc_rows

    table = Table(title="locnet-slam demo: simulated town (session 0 mapped, session 1 relocalized)")
    table.add_column("stage")
    table.add_column("result")
    m = map_result.metrics
    table.add_row("mapping", f"{map_result.frames} frames, {len(map_result.keyframes)} keyframes, "
                  f"loops {map_result.loops_proposed} proposed / {map_result.loops_accepted} accepted, {map_result.hz:.1f} Hz")  # fmt: skip
    if m:
        table.add_row("ATE RMSE", f"SLAM {m['ate_m']:.2f} m vs KISS-ICP odometry {m['ate_odometry_m']:.2f} m")
    if map_result.quality is not None:
        table.add_row("map quality (no truth)", map_result.quality.headline())
    for row in reloc_rows(reloc_results):
        start = row.pop("start (route pose)")
        table.add_row(f"relocalize from route pose {start}", ", ".join(f"{k} {v}" for k, v in row.items()))
    table.add_row("time", ", ".join(f"{k} {v:.0f} s" for k, v in seconds.items()))
    return table
