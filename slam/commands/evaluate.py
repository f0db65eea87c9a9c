"""``locnet-slam evaluate``: the LocNet paper's place-recognition evaluation, LocNet against the baselines."""

from __future__ import annotations

import time
from pathlib import Path

import typer
from rich.table import Table

from slam.commands.common import ConfigOption, ProgressBar, SetOption, console, fail, make_config, run_guarded
from slam.config import save_config

EPILOG = """
Examples:

  locnet-slam evaluate --out eval/     # Tables I and II, PR curves, Fig. 4, report.md (simulations cached)

  locnet-slam evaluate --out eval_quick/ --set eval.sequences=[06] --set eval.frame_step=10

  locnet-slam evaluate --out eval_w/ --weights my_weights.pt --cache /data/locnet-cache

  locnet-slam evaluate --out eval_pp/ --set 'eval.methods=[locnet++,locnet,scan-context]'
"""


def command(
    out: Path = typer.Option(
        ..., "--out", "-o", help="Output folder: report.md, tables.md, results.csv, *.png, config.yaml."
    ),
    weights: Path | None = typer.Option(
        None, "--weights", help="LocNet weights (default: the weights shipped with locnet)."
    ),
    pp_weights: Path | None = typer.Option(
        None, "--pp-weights", help="LocNet++ weights (default: the shipped ones; with eval.methods naming locnet++)."
    ),
    cache: Path | None = typer.Option(
        None, "--cache", help="Cache of simulated-drive descriptors (default ~/.cache/locnet-slam)."
    ),
    config_path: Path | None = ConfigOption,
    sets: list[str] | None = SetOption,
) -> None:
    """F1max over exhaustive pair matching (Tables I, II), PR curves and localization probability (Fig. 4), on
    the training and the held-out world family."""
    from locnet.evaluate import LABELS
    from slam.paper_evaluation import Evaluation, write_outputs

    config = make_config(config_path, sets)
    try:
        evaluation = run_guarded(Evaluation, config, weights, cache, pp_weights)
    except ValueError as exc:
        fail(str(exc))
    started = time.perf_counter()
    with ProgressBar() as bar:

        def on_stage(name: str):
            task = bar.add_task(name, total=None)

            def on_scan(done: int, total: int) -> None:
                bar.update(task, completed=done, total=total)

            return on_scan

        result = evaluation.run(on_stage)
    seconds = {"total": time.perf_counter() - started}
    paths = write_outputs(result, config, out, seconds)
    save_config(config, out)
    for world, family in result.items():
        columns = list(next(iter(family.table2.values())))
        table = Table("method", *columns, title=f"F1max at p = 3 m, {world} world family")
        for method, row in family.table2.items():
            table.add_row(LABELS[method], *(f"{row[c]:.3f}" for c in columns))
        console.print(table)
    console.print(f"report {paths['report']} ({seconds['total']:.0f} s)")
