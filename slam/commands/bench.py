"""``locnet-slam bench``: per-stage cost, index and route scaling, and peers, each against a baseline measured
in the same run (``slam.benchmarks.stages``)."""

from __future__ import annotations

from pathlib import Path

import typer

from slam.commands.common import console

EPILOG = """
Examples:

  locnet-slam bench --quick                          # ~3 min once its simulated logs are cached

  locnet-slam bench --out tools/output/bench.md      # full: the town at 10 Hz, index up to 1e6, peers (~20 min)
"""


def command(
    quick: bool = typer.Option(False, "--quick", help="Short logs, index sizes up to 1e5."),
    out: Path | None = typer.Option(
        None,
        "--out",
        "-o",
        help="Markdown report (default tools/output/bench[_quick].md under the working directory); the simulated "
        "logs are cached in bench_logs/ next to it.",
    ),
) -> None:
    """Benchmark every stage against KISS-ICP and the sensor period, index/route scaling, and peers (KISS-SLAM, MapClosures)."""
    from slam.benchmarks import stages  # heavy (torch, open3d): imported when the command runs, as the others do

    stages.run(quick, out, console)
