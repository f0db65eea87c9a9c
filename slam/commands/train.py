"""``locnet-slam train``: train LocNet's (or LocNet++'s, ``model.method``) siamese network on drive logs with
ground truth."""

from __future__ import annotations

import time
from pathlib import Path

import typer
from rich.table import Table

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
from slam.config import dump_config

EPILOG = """
Examples:

  locnet-slam train --data train/p11-s0 --data train/p11-s1 --out weights.pt --epochs 12

  locnet-slam train --data train/p11-s0 --out weights.pt --epochs 20 --resume   # continue to 20 epochs

  tools/train_weights.sh    # reproduces the shipped locnet/weights/locnet_weights.pt
"""


def command(
    data: list[Path] = typer.Option(
        ..., "--data", "-d", help="Drive log with ground truth (repeatable; any format the loaders read)."
    ),
    out: Path = typer.Option(
        ..., "--out", "-o", help="Checkpoint to write (its optimizer state goes to NAME.resume.pt)."
    ),
    epochs: int | None = typer.Option(None, "--epochs", help="Total epochs (default: train.epochs)."),
    resume: bool = typer.Option(False, "--resume", help="Continue from --out and its .resume.pt."),
    frames: str | None = FramesOption,
    cache: Path | None = typer.Option(
        None, "--cache", help="Representation cache folder (default ~/.cache/locnet-slam)."
    ),
    config_path: Path | None = ConfigOption,
    sets: list[str] | None = SetOption,
) -> None:
    """Train LocNet or LocNet++ (--set model.method=locnet++; contrastive loss on mined pairs) and write a
    calibrated, resumable checkpoint."""
    from locnet.dataset import TrainingSet
    from locnet.train import Trainer
    from slam.datasets.base import FrameRange
    from slam.datasets.registry import open_drive_log
    from slam.representation_cache import DEFAULT_CACHE, cache_representations

    config = make_config(config_path, sets)
    total_epochs = epochs or config.train.epochs
    started = time.perf_counter()
    try:
        selection = FrameRange.parse(frames)
    except ValueError as exc:
        fail(str(exc))
    logs = [run_guarded(open_drive_log, path, config.data) for path in data]
    caches = []
    skipped: list[str] = []  # with data.on_bad_frame=skip: reported once training is done
    with ProgressBar() as bar:
        for path, log in zip(data, logs):
            indices = selection.indices(len(log))
            task = bar.add_task(f"representations {path.name}", total=len(indices))
            caches.append(run_guarded(cache_representations, log, config.representation, cache or DEFAULT_CACHE,
                                      indices, lambda: bar.advance(task), config.data.on_bad_frame,
                                      lambda index, error: skipped.append(f"frame {index} skipped: {error}"),
                                      config.train.augment))  # fmt: skip
            bar.update(task, completed=len(indices))
    prepared = time.perf_counter()
    try:
        trainer = Trainer(TrainingSet.load(caches), config.representation, config.model, config.train,
                          config.eval.exclude_window_s)  # fmt: skip
        if resume:
            run_guarded(trainer.resume, out)
    except ValueError as exc:
        fail(str(exc))
    positives = int(trainer.train_pairs[:, 2].sum())
    console.print(f"{len(trainer.data)} scans, {len(trainer.train_pairs)} training pairs ({positives} positive), "
                  f"{len(trainer.val_pairs)} validation pairs")  # fmt: skip
    table = Table(
        "epoch", "train loss", "val loss", "val F1max", "threshold", title=f"{config.model.method} training -> {out}"
    )
    with ProgressBar() as bar:
        task = bar.add_task("training", total=trainer.batches_per_epoch * max(total_epochs - trainer.epoch, 0))

        def on_epoch(result) -> None:
            table.add_row(str(result.epoch), f"{result.train_loss:.3f}", f"{result.val_loss:.3f}",
                          f"{result.val_f1max:.3f}", f"{result.threshold:.3f}")  # fmt: skip

        trainer.run(total_epochs, out, on_batch=lambda: bar.advance(task), on_epoch=on_epoch)
    out.with_suffix(".yaml").write_text(dump_config(config))  # the training config, next to the weights
    console.print(table)
    console.print(f"representations {prepared - started:.0f} s, training {time.perf_counter() - prepared:.0f} s; "
                  f"weights {out} ({out.stat().st_size / 1e6:.1f} MB), config {out.with_suffix('.yaml')}")  # fmt: skip
    if skipped:
        console.print(f"left out of training (data.on_bad_frame=skip): {len(skipped)} bad frames")
    for line in skipped:
        console.print(f"[yellow]warning:[/] {line}")
