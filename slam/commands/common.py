"""Options and helpers shared by the subcommands."""

from __future__ import annotations

from pathlib import Path

import typer
import yaml
from pydantic import ValidationError
from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from locnet.errors import InputError
from slam.config import PipelineConfig, load_config

console = Console(stderr=True)

ConfigOption = typer.Option(None, "--config", "-c", help="YAML config (see `locnet-slam dump-config`).")
FramesOption = typer.Option(
    None, "--frames", help="Frame selection START:STOP:STEP (a Python slice: STOP exclusive, any part optional)."
)
RerunOption = typer.Option("off", "--rerun", help="off | spawn | save:PATH.rrd | connect:ADDR")
SetOption = typer.Option(None, "--set", help="Override a config value, e.g. --set reloc.particles=500 (repeatable).")
MapWeightsOption = typer.Option(None, "--weights", "-w", help="LocNet or LocNet++ weights (default: the shipped ones).")
MapMethodOption = typer.Option(
    None,
    "--method",
    help="Fingerprints: locnet++rerank (default) | locnet++ | locnet++sc | locnet | fast-histogram | scan-context | spin-image | esf.",
)


class ProgressBar(Progress):
    """rich's live progress bar (one row per task: description, bar, done/total, elapsed, remaining) on a terminal.

    Elsewhere (a pipe, a log file) the live bar would show only once it ends, so each task prints a plain line
    instead whenever it passes another ``step_percent`` per cent.
    """

    def __init__(self, step_percent: float = 5.0, output: Console | None = None):
        output = output or console
        self.plain = not output.is_terminal
        self.step_percent = step_percent
        self._printed_steps: dict[TaskID, int] = {}
        super().__init__(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                         TimeRemainingColumn(), console=output, disable=self.plain)  # fmt: skip

    def update(self, task_id: TaskID, **changes) -> None:
        super().update(task_id, **changes)
        self._print_line(task_id)

    def advance(self, task_id: TaskID, advance: float = 1) -> None:
        super().advance(task_id, advance)
        self._print_line(task_id)

    def _print_line(self, task_id: TaskID) -> None:
        if not self.plain:
            return
        task = next(t for t in self.tasks if t.id == task_id)
        if not task.total:  # total not known yet
            return
        steps = int(min(task.percentage, 100.0) // self.step_percent)
        if steps <= self._printed_steps.get(task_id, 0):
            return
        self._printed_steps[task_id] = steps
        remaining = "" if task.finished or task.time_remaining is None else f", {task.time_remaining:.0f} s left"
        line = (f"{task.description}: {task.completed:g}/{task.total:g} ({task.percentage:.0f} %), "
                f"{task.elapsed or 0.0:.0f} s elapsed{remaining}")  # fmt: skip
        self.console.print(line, markup=False, emoji=False, highlight=False, soft_wrap=True)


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
