"""atomic: the one writer: a complete new entry or the old one, never half of either."""

import os

import pytest

from meshformer_core.formats import atomic
from meshformer_core.shared.errors import InputError


def _listing(folder):
    return sorted(os.listdir(folder))


def test_a_folder_is_replaced_whole_and_no_staging_is_left(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    (target / "old.txt").write_text("old")
    with atomic.replaced_folder(target) as folder:
        (folder / "new.txt").write_text("new")
        assert _listing(target) == ["old.txt"]  # nothing changes before the end
    assert _listing(target) == ["new.txt"] and _listing(tmp_path) == ["out"]


def test_a_failed_write_leaves_the_previous_files_untouched(tmp_path):
    (tmp_path / "a.obj").write_text("old obj")
    with pytest.raises(RuntimeError):
        with atomic.staged(tmp_path) as staging:
            (staging / "a.obj").write_text("half")
            raise RuntimeError("disk full")
    assert _listing(tmp_path) == ["a.obj"] and (tmp_path / "a.obj").read_text() == "old obj"


def test_a_failed_rename_rolls_back_the_files_already_moved(tmp_path, monkeypatch):
    for name in ("a.mtl", "a.obj"):
        (tmp_path / name).write_text(f"old {name}")
    real_replace = os.replace

    def failing_replace(source, target):
        # The second new file cannot be moved in: the first must be taken back out.
        if str(target) == str(tmp_path / "a.obj") and "new" in str(source):
            raise OSError(28, "No space left on device")
        real_replace(source, target)

    monkeypatch.setattr(atomic.os, "replace", failing_replace)
    with pytest.raises(OSError):
        with atomic.staged(tmp_path) as staging:
            for name in ("a.mtl", "a.obj", "a_albedo.png"):
                (staging / name).write_text(f"new {name}")
    assert _listing(tmp_path) == ["a.mtl", "a.obj"]
    assert [(tmp_path / n).read_text() for n in ("a.mtl", "a.obj")] == ["old a.mtl", "old a.obj"]


def test_a_file_where_a_folder_goes_is_an_input_error(tmp_path):
    (tmp_path / "out").write_text("a file")
    with pytest.raises(InputError, match="not a folder"):
        with atomic.replaced_folder(tmp_path / "out") as folder:
            (folder / "x").write_text("x")
    assert (tmp_path / "out").read_text() == "a file" and _listing(tmp_path) == ["out"]


def test_an_unwritable_parent_is_an_input_error(tmp_path):
    (tmp_path / "file.txt").write_text("not a folder")
    with pytest.raises(InputError, match="cannot write"):
        with atomic.replaced_file(tmp_path / "file.txt" / "x.png"):
            pass
