"""``locnet-slam dump-config``: the full default configuration as YAML."""

from __future__ import annotations

from pathlib import Path

import typer

from slam.config import PipelineConfig, dump_config

EPILOG = "Example: locnet-slam dump-config --out my.yaml  (then: locnet-slam map LOG --out MAP -c my.yaml)"


def command(out: Path | None = typer.Option(None, "--out", "-o", help="Write here instead of stdout.")) -> None:
    """Write the full default configuration (every stage's section) as YAML."""
    text = dump_config(PipelineConfig().finalize())
    if out is None:
        typer.echo(text, nl=False)
    else:
        out.write_text(text)
        typer.echo(f"wrote {out}")
