"""Atomic file writing: write ``<target>.partial`` beside the target, then rename."""

from __future__ import annotations

import contextlib
import hashlib
import os
from collections.abc import Iterator
from pathlib import Path

from myrmb_data.errors import MyRMBError


def file_sha256(path: Path) -> str:
    """SHA-256 of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def partial_path(target: Path) -> Path:
    return target.with_name(target.name + ".partial")


def check_writable(target: Path, force: bool = False) -> None:
    """Refuse an existing target without ``force`` and a target whose folder cannot be written."""
    target = Path(target)
    if target.exists() and not force:
        raise MyRMBError(f"{target}: already exists (pass --force to overwrite)")
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise MyRMBError(f"{target}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise MyRMBError(f"{target}: folder {parent} is not writable")


@contextlib.contextmanager
def atomic_target(target: Path, force: bool = False) -> Iterator[Path]:
    """Yield a temporary path to write; on success it replaces ``target``, on error it is removed.

    An interrupted write never leaves a file under the final name.
    """
    target = Path(target)
    check_writable(target, force)
    tmp = partial_path(target)
    tmp.unlink(missing_ok=True)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
