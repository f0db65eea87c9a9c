"""A `locnet-slam map` run killed by a real signal while it works leaves the previous map at --out whole and
loadable, and no half map that looks whole."""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from slam.map_io import MANIFEST, load_prior_map

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def log(simulated_log) -> Path:
    return simulated_log("0:36")


@pytest.fixture(scope="module")
def previous_map(log, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("maps") / "map"
    done = subprocess.run(_map_command(log, out, "0:8"), capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return out, {p.relative_to(out).as_posix(): p.read_bytes() for p in out.rglob("*") if p.is_file()}


def _map_command(log: Path, out: Path, frames: str, *extra: str) -> list[str]:
    return [sys.executable, "-m", "slam.cli", "map", str(log), "--out", str(out), "--frames", frames,
            "--method", "fast-histogram", *extra]  # fmt: skip


def _kill_while_mapping(log: Path, out: Path, sig: int, after_frames: int) -> subprocess.Popen:
    """Start an --overwrite run over all frames and send ``sig`` once the progress bar shows ``after_frames``."""
    # FORCE_COLOR: rich draws its live progress bar (frames done) on a pipe too
    env = {**os.environ, "COLUMNS": "200", "PYTHONUNBUFFERED": "1", "FORCE_COLOR": "1"}
    process = subprocess.Popen(_map_command(log, out, "0:30", "--overwrite"), stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
                               env=env)  # fmt: skip
    seen = b""
    deadline = time.monotonic() + 120
    os.set_blocking(process.stderr.fileno(), False)
    while time.monotonic() < deadline and process.poll() is None:
        seen += process.stderr.read() or b""  # non-blocking: None while nothing new arrived
        counts = [int(done) for done in re.findall(rb"(\d+)/30", seen)]
        if counts and max(counts) >= after_frames:
            break
        time.sleep(0.05)
    assert process.poll() is None, f"the run ended before it could be killed:\n{seen.decode(errors='replace')}"
    process.send_signal(sig)
    process.wait(timeout=60)
    return process


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_killed_run_keeps_the_previous_map(sig, log, previous_map):
    out, before = previous_map
    process = _kill_while_mapping(log, out, sig, after_frames=6)
    assert process.returncode != 0
    after = {p.relative_to(out).as_posix(): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before, "the previous map changed"
    prior = load_prior_map(out)  # checksums verified
    assert prior.manifest["created"]["frame_range"] == "0:8:" and len(prior.frame_poses) == 8
    # Whatever the killed run left next to it is not a map: no folder there carries a manifest.
    leftovers = [p for p in out.parent.iterdir() if p != out]
    assert not any((p / MANIFEST).exists() for p in leftovers if p.is_dir()), leftovers


def test_killed_first_run_leaves_nothing_that_looks_like_a_map(log, tmp_path):
    out = tmp_path / "new_map"
    _kill_while_mapping(log, out, signal.SIGKILL, after_frames=4)
    assert not (out / MANIFEST).exists()
    with pytest.raises(Exception, match="no prior map|not a prior map"):
        load_prior_map(out)
    np.testing.assert_equal(sorted(p.name for p in tmp_path.iterdir() if (p / MANIFEST).exists()), [])
