"""Progress where nobody watches a terminal: a plain line every few per cent, not one bar at the very end."""

import io
import os
import re
import subprocess
import sys

from rich.console import Console

from slam.commands.common import ProgressBar


def lines_of(output: Console) -> list[str]:
    return output.file.getvalue().splitlines()


def test_plain_lines_every_five_percent_when_not_a_terminal():
    output = Console(file=io.StringIO(), force_terminal=False, width=80)
    with ProgressBar(output=output) as bar:
        task = bar.add_task("mapping", total=40)
        for _ in range(40):
            bar.advance(task)
    lines = lines_of(output)
    assert len(lines) == 20
    done = [int(re.match(r"mapping: (\d+)/40 \((\d+) %\)", line).group(1)) for line in lines]
    assert done == list(range(2, 41, 2))
    assert lines[-1].startswith("mapping: 40/40 (100 %), ") and "elapsed" in lines[-1] and "left" not in lines[-1]


def test_jumps_print_one_line_and_an_unknown_total_none():
    output = Console(file=io.StringIO(), force_terminal=False, width=80)
    with ProgressBar(output=output) as bar:
        task = bar.add_task("simulate kitti00", total=None)
        bar.update(task, completed=5)  # no total yet: no share to report
        bar.update(task, completed=13, total=40)  # 32.5 %: one line, not six
        bar.update(task, completed=13, total=40)
        bar.update(task, completed=14, total=40)  # 35 %
        other = bar.add_task("second", total=3)
        bar.advance(other, 3)
    assert [line.split(",")[0] for line in lines_of(output)] == [
        "simulate kitti00: 13/40 (32 %)",
        "simulate kitti00: 14/40 (35 %)",
        "second: 3/3 (100 %)",
    ]


def test_a_terminal_gets_the_live_bar_and_no_lines():
    output = Console(file=io.StringIO(), force_terminal=True, width=80)
    with ProgressBar(output=output) as bar:
        task = bar.add_task("mapping", total=40)
        for _ in range(40):
            bar.advance(task)
    assert "mapping: " not in output.file.getvalue()
    assert "40/40" in output.file.getvalue()  # rich's own bar


def test_cli_progress_on_a_pipe(tmp_path):
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "slam.cli",
            "simulate",
            "--route",
            "town",
            "--sensor",
            "vlp16",
            "--frames",
            "0:4",
            "--out",
            str(tmp_path / "log"),
        ],  # fmt: skip
        capture_output=True,
        text=True,
        timeout=300,
        env={k: v for k, v in os.environ.items() if k not in ("FORCE_COLOR", "TTY_COMPATIBLE")},  # a plain pipe
    )
    assert done.returncode == 0, done.stderr
    progress = [line for line in done.stderr.splitlines() if line.startswith("simulating: ")]
    assert [line.split(" (")[0] for line in progress] == [f"simulating: {k}/4" for k in range(1, 5)]
