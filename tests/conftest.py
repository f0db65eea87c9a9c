"""Fixtures shared by the test modules: the shared data folder beside the repository (real KITTI and HDL-32E
scans, the real KITTI trajectories), and short simulated drive logs built once per test session."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from slam.datasets.base import FrameRange
from slam.sim import simulate_drive

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"  # ../shared/data beside the repository


@pytest.fixture(scope="session")
def shared_file() -> Callable[[str], Path]:
    """``shared_file("kitti/poses/00.txt")``: the path under ../shared/data, or the test is skipped saying what
    is missing (the data is not part of the repository)."""

    def require(relative: str) -> Path:
        path = SHARED_DATA / relative
        if not path.exists():
            pytest.skip(f"shared data not found: {path} (see ../shared/data/README.md)")
        return path

    return require


@pytest.fixture(scope="session")
def simulated_log(tmp_path_factory) -> Callable[..., Path]:
    """``simulated_log(frames="0:30", route="town", sensor="vlp16", session=0)``: a simulated drive log in the
    KITTI layout, simulated on first use and shared by every test that asks for the same one. Tests read it
    and never write into it."""
    logs: dict[tuple, Path] = {}

    def log(frames: str, route: str = "town", sensor: str = "vlp16", session: int = 0) -> Path:
        key = (frames, route, sensor, session)
        if key not in logs:
            folder = tmp_path_factory.mktemp(f"{route}-{sensor}-s{session}")
            logs[key] = simulate_drive(
                route, sensor, session, folder / "log", FrameRange.parse(frames), seed=0, progress=False
            )
        return logs[key]

    return log
