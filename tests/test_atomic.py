"""slam.atomic: a file or folder is replaced whole or not at all, and no temporary stays behind."""

import os

import pytest

from slam import atomic
from slam.atomic import atomic_file, atomic_folder


def _tree(folder):
    return {p.relative_to(folder).as_posix(): p.read_text() for p in folder.rglob("*") if p.is_file()}


@pytest.mark.parametrize("error", [RuntimeError("disk full"), KeyboardInterrupt()])
def test_a_failed_file_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path, error):
    target = tmp_path / "poses.txt"
    target.write_text("old")
    with pytest.raises(type(error)):
        with atomic_file(target) as tmp:
            tmp.write_text("half of the new")
            assert target.read_text() == "old"  # nothing visible before the end
            raise error
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["poses.txt"]


def test_a_file_write_replaces_the_file_and_creates_its_folder(tmp_path):
    target = tmp_path / "new" / "poses.txt"
    with atomic_file(target) as tmp:
        assert tmp.parent == target.parent and tmp.name.startswith(".poses.txt.")
        tmp.write_text("first")
    with atomic_file(target) as tmp:
        tmp.write_text("second")
    assert target.read_text() == "second"
    assert [p.name for p in target.parent.iterdir()] == ["poses.txt"]


def test_a_failed_folder_write_keeps_the_old_folder_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "map"
    target.mkdir()
    (target / "manifest.json").write_text("old manifest")
    (target / "sub").mkdir()
    (target / "sub" / "points").write_text("old points")
    before = _tree(target)
    with pytest.raises(RuntimeError, match="disk full"):
        with atomic_folder(target) as tmp:
            assert tmp.parent == tmp_path and not any(tmp.iterdir())
            (tmp / "manifest.json").write_text("new manifest")
            raise RuntimeError("disk full")
    assert _tree(target) == before
    assert [p.name for p in tmp_path.iterdir()] == ["map"]


def test_a_folder_write_replaces_the_whole_folder(tmp_path):
    target = tmp_path / "map"
    target.mkdir()
    (target / "stale.txt").write_text("from the previous run")
    with atomic_folder(target) as tmp:
        (tmp / "manifest.json").write_text("new")
        assert (target / "stale.txt").is_file()  # the old folder is whole until the new one is complete
    assert _tree(target) == {"manifest.json": "new"}
    assert [p.name for p in tmp_path.iterdir()] == ["map"]


def test_a_failed_swap_puts_the_old_folder_back(tmp_path, monkeypatch):
    target = tmp_path / "map"
    target.mkdir()
    (target / "manifest.json").write_text("old")
    renames, real_replace = [], os.replace

    def replace(src, dst):  # the old folder moves aside, then moving the new one in fails
        renames.append((src, dst))
        if len(renames) == 2:
            raise OSError("rename failed")
        real_replace(src, dst)

    monkeypatch.setattr(atomic.os, "replace", replace)
    with pytest.raises(OSError, match="rename failed"):
        with atomic_folder(target) as tmp:
            (tmp / "manifest.json").write_text("new")
    assert len(renames) == 3 and _tree(target) == {"manifest.json": "old"}
    assert [p.name for p in tmp_path.iterdir()] == ["map"]
