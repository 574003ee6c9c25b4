"""``myrmb export``: a build in the formats users already load.

- ``hf`` (``exports.hf``): Parquet shards per task and split that Hugging Face
  ``datasets.load_dataset(DIR, "high")`` loads, typed (views as ``Image``, categories as ``ClassLabel``,
  splits ``train``/``validation``/``test``), each distorted row carrying its reference's views, and a
  Hub-ready ``README.md`` card.
- ``iqa-folder`` (``exports.folder``): a folder per task, one PNG per view and sample named as KADID-10k
  names its images, with pyiqa's full-reference ``meta_info.csv``, a no-reference ``meta_info_nr.csv``
  and a KADID-10k ``dmos.csv``.
- ``lerobot`` (``exports.lerobot``): a LeRobot v3.0 dataset per task (``meta/info.json``, episodes,
  ``observation.images.<view>``, ``observation.state``, ``action``, the label as ``quality.q``).

Every export streams from the file (memory does not grow with the dataset), is written into a temporary
folder beside ``DIR`` and renamed into place when complete, refuses an existing ``DIR`` without
``force``, and records the source build's content digest in ``DIR/export.json``. Field keys are the
file's paths with dots (``images/side`` -> ``images.side``), as ``MyRMBDataset`` names them.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import re
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from myrmb_data import __version__
from myrmb_data.core.errors import MyRMBError, require_extra, setting
from myrmb_data.core.fileio import atomic_folder, read_json
from myrmb_data.core.progress import no_stage
from myrmb_data.store import DatasetFile

# format -> (module that writes it, the optional package it needs as (module, extra) or None)
WRITERS = {
    "hf": ("myrmb_data.exports.hf", ("datasets", "hf")),
    "iqa-folder": ("myrmb_data.exports.folder", None),
    "lerobot": ("myrmb_data.exports.lerobot", ("datasets", "hf")),
}
FORMATS = tuple(WRITERS)
BLOCK = 256  # rows read from the file at a time


def png_bytes(rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise MyRMBError("PNG encoding failed")
    return buf.tobytes()


RECORD = "export.json"
_SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]{0,127}")


def file_name(name: str, what: str) -> str:
    """``name`` (made from a file's data: a sample id, a view) as one path component, refused unless it
    is plain (a letter or digit, then letters, digits and ``._+-``: no separator, no ``.`` or ``..``), so
    no export writes outside its folder."""
    if not _SAFE_NAME.fullmatch(name):
        raise MyRMBError(f"{what} {name!r} cannot name a file (letters, digits and ._+- only)")
    return name


def _record(out: Path, fmt: str, source: Path, f: DatasetFile, counts: dict) -> None:
    info = {
        "format": fmt,
        "source": str(source),
        "source_content_digest": f.digest,
        "toolkit_version": __version__,
        "rows": counts,
        "entries": sorted([*os.listdir(out), RECORD]),  # what --force may replace, and nothing else
    }
    (out / RECORD).write_text(json.dumps(info, indent=1, sort_keys=True) + "\n")


def _check_replaceable(out: Path) -> None:
    """``--force`` replaces an earlier export of this toolkit, recognised by its record, holding only
    what that export wrote; any other folder is the user's and is refused."""
    record = out / RECORD
    info = read_json(record, "export record") if record.is_file() else None
    entries = info.get("entries") if isinstance(info, dict) else None
    if not isinstance(entries, list):
        raise MyRMBError(
            f"{out}: not an export of this toolkit (no {RECORD} listing its files); "
            f"{setting('force', True)} replaces only "
            "an earlier export, never a folder of other files"
        )
    others = sorted(set(os.listdir(out)) - set(map(str, entries)))
    if others:
        raise MyRMBError(
            f"{out}: holds {others[0]!r}{f' and {len(others) - 1} more' if len(others) > 1 else ''}, which "
            f"its export did not write; {setting('force', True)} would delete it (move it, or export "
            "elsewhere)"
        )


@contextlib.contextmanager
def _quiet(extra: tuple[str, str] | None) -> Iterator[None]:
    """No progress bars of the ``datasets`` library while an export uses it (the export shows its own)."""
    if extra is None or extra[0] != "datasets":
        yield
        return
    import datasets

    was = datasets.is_progress_bar_enabled() if hasattr(datasets, "is_progress_bar_enabled") else True
    datasets.disable_progress_bars()
    try:
        yield
    finally:
        if was:
            datasets.enable_progress_bars()


def export(
    path: Path,
    fmt: str,
    out: Path,
    *,
    force: bool = False,
    episodes: int | None = None,
    trust_pickle: bool = False,
    progress=None,
    stage=None,
) -> dict:
    """Export the dataset file ``path`` as ``fmt`` into the folder ``out``; returns rows (lerobot: frames)
    per task/split. ``episodes`` (lerobot only) keeps the first that many references of each split;
    ``trust_pickle`` lets the lerobot export read a source of pickles again (luo-raw).
    ``stage`` (``StageTimer.stage``) shows it as one progress bar over every row of the build exported."""
    if fmt not in WRITERS:
        raise MyRMBError(f"unknown export format {fmt!r}; valid: {', '.join(FORMATS)}")
    module, extra = WRITERS[fmt]
    if extra is not None:
        require_extra(*extra, f"export {setting('format', fmt)}")
    if episodes is not None and fmt != "lerobot":
        raise MyRMBError(f"a limit on episodes applies to the lerobot format only, not {fmt}")
    options = {"episodes": episodes, "trust_pickle": trust_pickle} if fmt == "lerobot" else {}
    writer = importlib.import_module(module)
    path, out = Path(path), Path(out)
    if force and out.is_dir() and not out.is_symlink():  # a link is refused as every output's is
        _check_replaceable(out)
    with DatasetFile(path, complete=True) as f:
        total = writer.rows(f, **options) if hasattr(writer, "rows") else sum(f.count(t) for t in f.tasks)
        with (
            (stage or no_stage)(f"export {fmt}", total) as step,
            atomic_folder(out, force, [path]) as tmp,
        ):
            try:
                with _quiet(extra):
                    counts = writer.write(f, tmp, progress or step, **options)
                _record(tmp, fmt, path, f, counts)
            except OSError as exc:  # a full disk, a quota, permissions: nothing of the export is kept
                raise MyRMBError(f"{out}: cannot write the export ({exc.strerror or exc})") from None
    return counts
