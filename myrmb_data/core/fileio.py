"""Safe file writing: a unique temporary file beside the target, fsync, then publish; and the one
refusal of an input path that is not a readable file.

Publishing is ``os.link`` (the target must not exist: a second writer that got there first wins and this
one is refused with one line) or, with ``force``, ``os.replace`` (the old file stays whole until the new
one is complete). The folder is fsynced after. A target that is one of the command's own inputs is
refused before any work, and a full or failing disk is one line that says nothing was replaced. The
temporary file's name carries its writer's PID, so a run after a SIGKILL removes the dead writer's file.
"""

from __future__ import annotations

import contextlib
import errno
import glob
import hashlib
import json
import os
import resource
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from myrmb_data.core.errors import MyRMBError, setting
from myrmb_data.core.signals import held

TEMP_SUFFIX = ".partial"  # every temporary file ends so (and .gitignore knows it)
_DISK_ERRORS = {errno.ENOSPC, errno.EDQUOT, errno.EIO, errno.EFBIG, errno.EROFS}


def file_sha256(path: Path) -> str:
    """SHA-256 of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def require_file(path: Path, what: str = "file") -> Path:
    """``path`` as a Path, refused in one line unless it names a readable regular file (``what`` names
    the kind): a FIFO or a device, which would block or never end, is refused before it is opened."""
    path = Path(path)
    if path.is_dir():
        raise MyRMBError(f"{path}: a folder, not a {what}")
    if path.exists() and not path.is_file():
        raise MyRMBError(f"{path}: not a regular file (a FIFO, socket or device), not a {what}")
    if not path.is_file():
        raise MyRMBError(f"{path}: no such {what}")
    if not os.access(path, os.R_OK):
        raise MyRMBError(f"{path}: not readable (permission denied)")
    return path


MAX_JSON_BYTES = 64 << 20


def _no_constants(name: str) -> float:
    raise ValueError(f"{name} is not a number JSON allows")


def read_json(path: Path, what: str = "JSON file", max_bytes: int = MAX_JSON_BYTES, constants: bool = True):
    """The parsed contents of a JSON file, or one MyRMBError naming it: not a readable regular file,
    larger than ``max_bytes``, not UTF-8, not JSON, nested deeper than Python's parser goes, or (without
    ``constants``) holding NaN or Infinity."""
    path = require_file(path, what)
    if path.stat().st_size > max_bytes:
        raise MyRMBError(f"{path}: not a valid {what} (larger than {max_bytes >> 20} MiB)")
    try:
        text = path.read_bytes().decode("utf-8")
        return json.loads(text, **({} if constants else {"parse_constant": _no_constants}))
    except OSError as exc:
        raise MyRMBError(f"{path}: not a readable {what} ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise MyRMBError(f"{path}: not a valid {what} (not UTF-8 text)") from None
    except RecursionError:
        raise MyRMBError(f"{path}: not a valid {what} (JSON nested too deeply)") from None
    except ValueError as exc:  # json.JSONDecodeError, or a NaN / Infinity refused
        raise MyRMBError(f"{path}: not a valid {what} (not JSON: {exc})") from None


MAX_CSV_BYTES = 64 << 20
MAX_CSV_LINE = 64 << 10  # bytes: a row of sample_id,score (or any table a user hands in) is far shorter
MAX_CSV_COLUMNS = 64


def check_csv(path: Path, what: str, max_bytes: int = MAX_CSV_BYTES) -> Path:
    """Refuse, before any parser builds it in memory, a user's CSV that is larger than ``max_bytes``, has
    a line longer than ``MAX_CSV_LINE`` bytes or a header of more than ``MAX_CSV_COLUMNS`` columns (a
    10 MB line of commas grew pandas past 14 GB)."""
    path = require_file(path, what)
    if path.stat().st_size > max_bytes:
        raise MyRMBError(f"{path}: larger than {max_bytes >> 20} MiB, the bound of a {what}")
    with open(path, "rb") as fh:
        for number, row in enumerate(iter(lambda: fh.readline(MAX_CSV_LINE + 1), b""), 1):
            if len(row) > MAX_CSV_LINE:
                raise MyRMBError(f"{path}: line {number} is longer than {MAX_CSV_LINE >> 10} KiB (a {what})")
            if number == 1 and row.count(b",") + 1 > MAX_CSV_COLUMNS:
                raise MyRMBError(
                    f"{path}: its header has {row.count(b',') + 1} columns, more than a {what}'s "
                    f"{MAX_CSV_COLUMNS}"
                )
    return path


def require_folder(path: Path, what: str = "folder") -> Path:
    """``path`` as a Path, refused in one line unless it names a folder (``what`` says whose)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise MyRMBError(f"{path}: a file, not a folder ({what})")
    if not path.is_dir():
        raise MyRMBError(f"{path}: no such folder ({what})")
    return path


def same_file(a: Path, b: Path) -> bool:
    """Whether two paths name one file (hard links and symlinks included); a missing path by its name."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return Path(a).resolve() == Path(b).resolve()


def check_writable(
    target: Path, force: bool = False, inputs: Iterable[Path | None] = (), folder: bool = False
) -> None:
    """Refuse an existing target without ``force``, a target that is one of ``inputs``, a target whose
    folder cannot be written, and (even with ``force``) a file where a folder goes or the reverse."""
    target = Path(target)
    if target.is_symlink():  # publishing would replace the link, or (dangling) write where it points
        raise MyRMBError(
            f"{target}: is a symbolic link (to {os.readlink(target)}); give the path to write itself"
        )
    for src in inputs:
        if src is not None and same_file(target, src):
            raise MyRMBError(f"{target}: is also an input of this command ({src}); write elsewhere")
    if target.exists() and target.is_dir() != folder:
        found, wanted = ("a folder", "file") if target.is_dir() else ("a file", "folder")
        raise MyRMBError(f"{target}: is {found}; this command writes a {wanted} there")
    if target.exists() and not force:
        raise MyRMBError(f"{target}: already exists (pass {setting('force', True)} to overwrite)")
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise MyRMBError(f"{target}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise MyRMBError(f"{target}: folder {parent} is not writable")
    _probe(target, parent)


def _probe(target: Path, parent: Path) -> None:
    """Create and remove a temporary file in ``parent``, so that a folder no file can be made in (a
    read-only mount, /proc; ``os.access`` says yes to root everywhere) is refused before any work, not
    when the output is published."""
    with held():  # a Ctrl-C between making and removing it would leave the probe behind
        try:
            fd, name = tempfile.mkstemp(
                prefix=f".{target.name}.{os.getpid()}.probe.", suffix=TEMP_SUFFIX, dir=parent
            )
        except OSError as exc:
            raise MyRMBError(f"{target}: cannot be written in {parent} ({exc.strerror})") from None
        os.close(fd)
        os.unlink(name)


def make_folder(folder: Path) -> Path:
    """Create ``folder`` (and its parents) where missing, or say in one line why it cannot be."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise MyRMBError(f"{folder}: exists and is not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise MyRMBError(f"{folder}: cannot be created ({exc.strerror})") from None
    return folder


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_folder(out: Path, force: bool = False, inputs: Iterable[Path | None] = ()) -> Iterator[Path]:
    """The folder counterpart of ``atomic_target``: yield a fresh temporary folder beside ``out`` that
    becomes ``out`` when the block completes (with ``force`` the old folder stays whole until then). The
    folder gets the usual permissions (0777 less the umask), not mkdtemp's 0700; on any error nothing
    of it is left."""
    out = Path(out)
    inputs = [Path(p) for p in inputs if p is not None]
    for src in inputs:
        if src.resolve().is_relative_to(out.resolve()):
            raise MyRMBError(f"{out}: is or holds {src}, an input of this command; write elsewhere")
    check_writable(out, force, inputs, folder=True)
    remove_stale_temps(out)
    parent = out.parent if str(out.parent) else Path(".")
    tmp = temp_beside(out, folder=True)
    os.chmod(tmp, 0o777 & ~_umask())
    old = None
    try:
        yield tmp
        if out.exists():
            old = Path(
                tempfile.mkdtemp(prefix=f".{out.name}.{os.getpid()}.old.", suffix=TEMP_SUFFIX, dir=parent)
            )
            old.rmdir()
            os.rename(out, old)
        os.rename(tmp, out)
        _fsync_dir(parent)
    finally:
        for leftover in (tmp, old):
            if leftover is not None and leftover.exists():
                shutil.rmtree(leftover)


def check_folder(
    folder: Path, names: Iterable[str], force: bool, inputs: Iterable[Path | None] = (), create: bool = True
) -> None:
    """For a command that writes several files into ``folder``: refuse before any work if one of them
    exists (without ``force``) or is an input. A missing folder is created, or with ``create=False``
    only checked to be creatable (the command makes it once it has something to write)."""
    folder = Path(folder)
    inputs = list(inputs)
    if folder.exists() and not folder.is_dir():
        raise MyRMBError(f"{folder}: exists and is not a folder")
    if not folder.exists() and not create:
        base = next(p for p in folder.absolute().parents if p.exists())
        if base.is_dir() and os.access(base, os.W_OK):
            with contextlib.suppress(MyRMBError):  # root passes os.access everywhere: make a file there
                _probe(folder, base)
                return
        raise MyRMBError(f"{folder}: cannot be created ({base} is not a writable folder)")
    make_folder(folder)
    for name in names:
        check_writable(folder / name, force, inputs)


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _publish(tmp: Path, target: Path, force: bool) -> None:
    if force:
        os.replace(tmp, target)
        return
    try:
        os.link(tmp, target)
    except FileExistsError:
        raise MyRMBError(
            f"{target}: appeared while this command was writing it (another writer?); "
            f"left as it is (pass {setting('force', True)} to overwrite)"
        ) from None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    return True


def remove_stale_temps(target: Path) -> list[Path]:
    """Remove the temporary files (or folders) of ``target`` whose writer is gone (killed by SIGKILL or
    a power cut); a live writer's are left alone. Returns what was removed."""
    target = Path(target)
    removed = []
    for tmp in target.parent.glob(f".{glob.escape(target.name)}.*{TEMP_SUFFIX}"):
        pid = tmp.name[len(target.name) + 2 :].split(".", 1)[0]
        if pid.isdigit() and not _pid_alive(int(pid)):
            if tmp.is_dir():
                shutil.rmtree(tmp, ignore_errors=True)
            else:
                tmp.unlink(missing_ok=True)
            removed.append(tmp)
    return removed


def check_space(target: Path, need: int) -> None:
    """Refuse to start a write of about ``need`` bytes that the disk (or the process's file-size limit)
    cannot take: HDF5 reports a write that fails late, at close, badly (a crash), so look before."""
    folder = target.parent if str(target.parent) else Path(".")
    free = shutil.disk_usage(folder).free
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    room = min(free, limit) if limit != resource.RLIM_INFINITY else free
    if need > room:
        kept = "the old file is untouched" if target.exists() else "nothing was written"
        what = (
            f"{free / 1e9:.2f} GB free in {folder}" if room == free else f"a file-size limit of {room} bytes"
        )
        raise MyRMBError(f"{target}: not written: needs about {need / 1e9:.2f} GB, {what}; {kept}")


def temp_beside(target: Path, folder: bool = False) -> Path:
    """A new temporary file (or, with ``folder``, folder) beside ``target``, named
    .<name>.<pid>.<random>.partial: unique per writer, so a later run can tell a dead writer's leftovers."""
    parent = target.parent if str(target.parent) else Path(".")
    kw = dict(prefix=f".{target.name}.{os.getpid()}.", suffix=TEMP_SUFFIX, dir=parent)
    try:
        if folder:
            return Path(tempfile.mkdtemp(**kw))
        fd, name = tempfile.mkstemp(**kw)
    except OSError as exc:  # a folder that says it is writable and is not (read-only mount, /proc)
        raise MyRMBError(f"{target}: cannot be written in {parent} ({exc.strerror})") from None
    os.close(fd)
    return Path(name)


@contextlib.contextmanager
def atomic_target(
    target: Path, force: bool = False, inputs: Iterable[Path | None] = (), need_bytes: int = 0
) -> Iterator[Path]:
    """Yield a fresh temporary path beside ``target`` to write; on success it becomes ``target``.

    On any error, Ctrl-C or SIGTERM the temporary file is removed and ``target`` is as it was.
    ``need_bytes``, where the writer knows it, is checked against the free space first.
    """
    target = Path(target)
    inputs = list(inputs)
    check_writable(target, force, inputs)
    if need_bytes:
        check_space(target, need_bytes)
    folder = target.parent if str(target.parent) else Path(".")
    remove_stale_temps(target)
    tmp = temp_beside(target)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; a published file gets the usual permissions
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        _publish(tmp, target, force)
        _fsync_dir(folder)
    except OSError as exc:
        if exc.errno in _DISK_ERRORS or "No space left" in str(exc):
            kept = "the old file is untouched" if target.exists() else "nothing was written there"
            raise MyRMBError(f"{target}: not written ({exc.strerror or exc}); {kept}") from None
        raise
    finally:
        tmp.unlink(missing_ok=True)
