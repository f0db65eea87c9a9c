"""Options and helpers shared by the subcommands."""

from __future__ import annotations

from pathlib import Path

import typer
import yaml
from pydantic import ValidationError
from rich.console import Console
from rich.markup import escape

from locnet.errors import InputError
from slam.config import PipelineConfig, load_config

console = Console(stderr=True)

ConfigOption = typer.Option(None, "--config", "-c", help="YAML config (see `locnet-slam dump-config`).")
FramesOption = typer.Option(
    None, "--frames", help="Frame selection START:STOP:STEP (a Python slice: STOP exclusive, any part optional)."
)
RerunOption = typer.Option("off", "--rerun", help="off | spawn | save:PATH.rrd | connect:ADDR")
SetOption = typer.Option(None, "--set", help="Override a config value, e.g. --set reloc.particles=500 (repeatable).")


def parse_sets(sets: list[str] | None) -> dict:
    out = {}
    for item in sets or []:
        if "=" not in item:
            raise typer.BadParameter(f"--set expects section.key=value, got {item!r}")
        key, value = item.split("=", 1)
        out[key.strip()] = yaml.safe_load(value)
    return out


def make_config(path: Path | None, sets: list[str] | None = None) -> PipelineConfig:
    try:
        return load_config(path, parse_sets(sets))
    except ValidationError as exc:  # one line per run, not pydantic's multi-line report
        problems = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors())
        fail(f"{path or '--set'}: invalid config ({problems})")
    except yaml.YAMLError as exc:
        fail(f"{path or '--set'}: not valid YAML ({' '.join(str(exc).split())})")
    except (FileNotFoundError, ValueError) as exc:
        fail(str(exc))


def fail(message: str, code: int = 2):
    # The message is text, not markup: rich would drop "[...]" and turn ":B:" into an emoji.
    console.print(f"[bold red]error:[/] {escape(message)}", emoji=False)
    raise typer.Exit(code)


def run_guarded(fn, *args, **kwargs):
    """Run a pipeline step; bad input (slam's DataError builds on locnet's InputError) becomes a one-line error
    instead of a traceback."""
    try:
        return fn(*args, **kwargs)
    except (InputError, FileNotFoundError) as exc:
        fail(str(exc))
