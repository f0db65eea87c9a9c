"""``locnet-slam bench``: per-stage cost, index and route scaling, and peers, each against a baseline measured
in the same run (runs tools/bench.py)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import typer

from slam.commands.common import console, fail

EPILOG = """
Examples:

  locnet-slam bench --quick                          # ~3 min once its simulated logs are cached

  locnet-slam bench --out tools/output/bench.md      # full: the town at 10 Hz, index up to 1e6, peers (~20 min)
"""

BENCH = Path(__file__).resolve().parents[2] / "tools" / "bench.py"


def command(
    quick: bool = typer.Option(False, "--quick", help="Short logs, index sizes up to 1e5."),
    out: Path | None = typer.Option(
        None, "--out", "-o", help="Markdown report (default tools/output/bench[_quick].md)."
    ),
) -> None:
    """Benchmark every stage against KISS-ICP and the sensor period, index/route scaling, and peers (KISS-SLAM, MapClosures)."""
    if not BENCH.is_file():
        fail(f"{BENCH}: the benchmark script ships with the source tree, not the installed package")
    spec = importlib.util.spec_from_file_location("locnet_bench", BENCH)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    module.run(quick, out, console)
