"""The one atomic writer of the core: every file or folder the core writes goes through `staged`.

Everything is written into a hidden staging folder beside the target (same file system, so moving
is a rename). Only when writing finished does each staged entry replace the entry of the same name
in the destination folder: the previous entries are first moved aside into the staging folder,
then the new ones renamed in; if any rename fails, the new entries are taken back out and the
previous ones restored. A reader never sees a half-written file or folder: each entry is either
the old one or the complete new one. A unit of several files (an OBJ with its MTL and textures)
is replaced as a unit except when the process dies between two renames (microseconds), where some
files are new and the rest old, each of them whole.
"""

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from meshformer_core.shared.errors import InputError

STAGING_PREFIX = ".meshformer-staging-"  # hidden folders of unfinished writes


def _staging_folder(parent: Path, target: Path) -> Path:
    """A new empty staging folder in `parent`; InputError naming `target` if it cannot be made."""
    try:
        parent.mkdir(parents=True, exist_ok=True)
        return Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=parent))
    except OSError as exc:
        raise InputError(f"cannot write {target}: {exc.strerror}",
                         "choose a folder you can write to") from exc


def _commit(new: Path, old: Path, parent: Path) -> None:
    """Move every entry of `new` into `parent`, replacing same-named entries (moved into `old`
    first); on any failure undo what was done and re-raise."""
    aside, placed = [], []
    try:
        for name in sorted(os.listdir(new)):
            target = parent / name
            if os.path.lexists(target):
                if target.is_dir() != (new / name).is_dir():
                    kind = "a folder" if target.is_dir() else "not a folder"
                    raise InputError(f"{target} exists and is {kind}",
                                     "choose another output path or remove it")
                os.replace(target, old / name)
                aside.append(name)
            os.replace(new / name, target)
            placed.append(name)
    except BaseException:
        for name in reversed(placed):
            os.replace(parent / name, new / name)
        for name in reversed(aside):
            os.replace(old / name, parent / name)
        raise


@contextmanager
def staged(parent, target=None) -> Iterator[Path]:
    """Yield an empty folder; what is written into it replaces, on a normal exit, the entries of
    the same names in folder `parent` (created if missing), all or nothing (module docstring).
    On an exception nothing in `parent` changes and the staging folder is removed. `target`
    names what is being written in the message when the staging folder cannot be made."""
    parent = Path(os.path.abspath(parent))
    staging = _staging_folder(parent, target or parent)
    new, old = staging / "new", staging / "old"
    try:
        new.mkdir()
        old.mkdir()
        yield new
        _commit(new, old, parent)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


@contextmanager
def replaced_folder(target) -> Iterator[Path]:
    """Yield the path (an empty folder) to write the new contents of folder `target` into; on a
    normal exit it replaces `target` (an existing folder is replaced whole), all or nothing."""
    target = Path(os.path.abspath(target))
    with staged(target.parent, target) as new:
        folder = new / target.name
        folder.mkdir()
        yield folder


@contextmanager
def replaced_file(target) -> Iterator[Path]:
    """Yield the path to write the new file `target` at; on a normal exit it replaces `target`."""
    target = Path(os.path.abspath(target))
    with staged(target.parent, target) as new:
        yield new / target.name
