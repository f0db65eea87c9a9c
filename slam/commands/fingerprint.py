"""``locnet-slam fingerprint``: one fingerprint row per scan of a drive log, as .npy."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import typer
from rich.table import Table

from slam.atomic import atomic_file
from slam.commands.common import (
    ConfigOption,
    FramesOption,
    ProgressBar,
    SetOption,
    console,
    fail,
    make_config,
    run_guarded,
)
from slam.config import save_config

EPILOG = """
Examples:

  locnet-slam fingerprint logs/k00s0 --out k00.npy

  locnet-slam fingerprint logs/k00s0 --out k00_sc.npy --method scan-context --frames 0:1000:2
"""


def command(
    data: Path = typer.Argument(..., help="Drive log (any format the loaders read)."),
    out: Path = typer.Option(..., "--out", "-o", help="Output .npy, (scans, d) float32."),
    method: str | None = typer.Option(
        None,
        "--method",
        help="locnet++rerank (default: map.fingerprint_method) | locnet++ | locnet++sc | locnet | fast-histogram | scan-context | spin-image | esf",
    ),
    frames: str | None = FramesOption,
    weights: Path | None = typer.Option(
        None, "--weights", help="LocNet or LocNet++ weights (default: the weights shipped with locnet)."
    ),
    config_path: Path | None = ConfigOption,
    sets: list[str] | None = SetOption,
) -> None:
    """Compute a global fingerprint of every selected scan (LocNet or a handcrafted baseline)."""
    from slam.datasets.base import FrameRange
    from slam.datasets.registry import open_drive_log
    from slam.fingerprints import load_fingerprinter

    config = make_config(config_path, sets)
    method = method or config.map.fingerprint_method
    try:
        fingerprinter = run_guarded(load_fingerprinter, method, weights, config)
        log = run_guarded(open_drive_log, data, config.data)
        indices = FrameRange.parse(frames).indices(len(log))
    except ValueError as exc:
        fail(str(exc))
    rows = np.empty((len(indices), fingerprinter.dim), dtype=np.float32)
    started = time.perf_counter()
    with ProgressBar() as bar:
        task = bar.add_task(f"fingerprints ({method})", total=len(indices))
        for row, index in enumerate(indices):
            rows[row] = run_guarded(lambda: fingerprinter(log[int(index)]))
            bar.advance(task)
    elapsed = time.perf_counter() - started
    with atomic_file(out) as tmp, open(tmp, "wb") as handle:
        np.save(handle, rows)
    save_config(config, out.parent)
    table = Table("method", "scans", "dim", "ms / scan", "weights sha256", title=f"fingerprints -> {out}")
    table.add_row(method, str(len(rows)), str(fingerprinter.dim), f"{1e3 * elapsed / len(rows):.1f}",
                  (fingerprinter.weights_sha256 or "-")[:12])  # fmt: skip
    console.print(table)
