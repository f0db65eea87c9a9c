"""The drive-log protocol every loader implements, and the description a loader registers itself with."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from slam.types import Frame


@runtime_checkable
class DriveLog(Protocol):
    """A sequence of LiDAR frames.

    ``gt_poses`` is (len, 4, 4) ``world_T_lidar`` or None; ``format`` names the loader.
    """

    format: str
    path: Path
    gt_poses: np.ndarray | None

    def __len__(self) -> int: ...

    def __getitem__(self, index: int) -> Frame: ...


@dataclass(frozen=True)
class LoaderSpec:
    """One drive-log format: ``detect(path)`` says whether it reads ``path``; ``slam.datasets.registry`` lists them."""

    name: str
    description: str
    detect: Callable[[Path], bool]
    open: Callable[..., DriveLog]  # open(path, config: DataConfig, sequence: str | None) -> DriveLog


@dataclass(frozen=True)
class FrameRange:
    """``START:STOP:STEP`` frame selection (Python slice semantics, STOP exclusive, any part optional)."""

    start: int | None = None
    stop: int | None = None
    step: int | None = None

    @classmethod
    def parse(cls, text: str | None) -> FrameRange:
        if not text:
            return cls()
        parts = text.split(":")
        if len(parts) > 3:
            raise ValueError(f"--frames must look like START:STOP:STEP, got {text!r}")
        try:
            values = [int(p) if p.strip() else None for p in parts] + [None] * (3 - len(parts))
        except ValueError:
            raise ValueError(f"--frames must hold integers like 0:500:2, got {text!r}") from None
        if len(parts) == 1:  # a single number means 'the first STOP frames'
            values = [None, values[0], None]
        if values[2] is not None and values[2] <= 0:
            raise ValueError(f"--frames step must be positive, got {values[2]}")
        return cls(*values)

    def indices(self, length: int) -> np.ndarray:
        if self.start is not None and self.start >= length:
            raise ValueError(f"--frames starts at {self.start} but the log has only {length} frames")
        idx = np.arange(length)[slice(self.start, self.stop, self.step)]
        if len(idx) == 0:
            raise ValueError(f"--frames {self} selects no frame of a log with {length} frames")
        return idx

    def __str__(self) -> str:
        f = lambda v: "" if v is None else str(v)  # noqa: E731
        return f"{f(self.start)}:{f(self.stop)}:{f(self.step)}"


class SubsetLog:
    """A view of a drive log restricted to a frame selection; indices refer to the view."""

    def __init__(self, log: DriveLog, indices: np.ndarray):
        self.log = log
        self.indices = np.asarray(indices, dtype=int)
        self.format = log.format
        self.path = log.path
        self.gt_poses = None if log.gt_poses is None else log.gt_poses[self.indices]

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, index: int) -> Frame:
        return self.log[int(self.indices[index])]
