"""atomic.py: a folder written by replace_folder is the old one or the complete new one, never a mix."""

from __future__ import annotations

import pytest

from motorbench.atomic import replace_folder


def test_replace_folder_swaps_the_complete_folder_in(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    (target / "old.txt").write_text("old")

    def write(staging):
        assert staging.parent == tmp_path and staging != target
        (staging / "new.txt").write_text("new")

    assert replace_folder(target, write) == target
    assert sorted(p.name for p in target.iterdir()) == ["new.txt"]
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # no staging or set-aside folder left


def test_a_failing_write_leaves_the_old_folder_and_no_staging(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    (target / "old.txt").write_text("old")

    def write(staging):
        (staging / "half.txt").write_text("half")
        raise OSError(28, "No space left on device")

    with pytest.raises(OSError, match="No space left"):
        replace_folder(target, write)
    assert sorted(p.name for p in target.iterdir()) == ["old.txt"]
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def test_replace_folder_creates_a_new_folder_and_its_parents(tmp_path):
    target = tmp_path / "a" / "b"
    replace_folder(target, lambda staging: (staging / "x.txt").write_text("x"))
    assert (target / "x.txt").read_text() == "x"
