"""Files and folders that appear whole or not at all.

Each is written under a temporary name beside its target (one file system, so the rename is atomic) and renamed
into place with ``os.replace`` only once complete. On any exception, Ctrl-C included, the temporary is removed and
the target is left as it was; a killed process leaves only a hidden temporary (``.NAME.*``), never a half target.
"""

from __future__ import annotations

import os
import secrets
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def _beside(path: Path, suffix: str) -> Path:
    """A hidden name beside ``path`` no other writer uses."""
    return path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}{suffix}")


@contextmanager
def atomic_file(path: Path | str) -> Iterator[Path]:
    """A temporary path beside ``path`` to write the file to; it replaces ``path`` when the block ends normally.

    The temporary name ends in ``.tmp``: writers that pick a format by the suffix must be told the format, and
    ``np.save`` given an open file (it appends ``.npy`` to a name without it)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _beside(path, ".tmp")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


@contextmanager
def atomic_folder(path: Path | str) -> Iterator[Path]:
    """An empty temporary folder beside ``path`` to fill; it takes ``path``'s place when the block ends normally.

    A folder already at ``path`` stays whole until the new one is complete, then is removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _beside(path, ".partial")
    tmp.mkdir()
    try:
        yield tmp
        _swap_into_place(tmp, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _swap_into_place(tmp: Path, path: Path) -> None:
    if not path.exists():
        os.replace(tmp, path)
        return
    old = _beside(path, ".old")
    os.replace(path, old)  # a rename within one folder: the old folder stays whole until removed
    try:
        os.replace(tmp, path)
    except BaseException:
        os.replace(old, path)
        raise
    finally:
        shutil.rmtree(old, ignore_errors=True)
