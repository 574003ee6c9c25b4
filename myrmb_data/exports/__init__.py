"""``myrmb export``: a build in the formats users already load.

- ``hf`` (``exports.hf``): Parquet shards per task and split that Hugging Face
  ``datasets.load_dataset(DIR, "high")`` loads, typed (views as ``Image``, categories as ``ClassLabel``,
  splits ``train``/``validation``/``test``), each distorted row carrying its reference's views, and a
  Hub-ready ``README.md`` card.
- ``iqa-folder`` (``exports.folder``): one PNG per view and sample, with pyiqa's full-reference
  ``meta_info.csv``, a no-reference ``meta_info_nr.csv`` and a KADID-10k ``dmos.csv``.
- ``lerobot`` (``exports.lerobot``): a LeRobot v3.0 dataset per task (``meta/info.json``, episodes,
  ``observation.images.<view>``, ``observation.state``, ``action``, the label as ``quality.q``).

Every export streams from the file (memory does not grow with the dataset), is written into a temporary
folder beside ``DIR`` and renamed into place when complete, refuses an existing ``DIR`` without
``force``, and records the source build's content digest in ``DIR/export.json``. Field keys are the
file's paths with dots (``images/side`` -> ``images.side``), as ``MyRMBDataset`` names them.
"""

from __future__ import annotations

import importlib
import json
from pathlib import Path

import cv2
import numpy as np

from myrmb_data import __version__
from myrmb_data.errors import MyRMBError, require_extra
from myrmb_data.fileio import atomic_folder
from myrmb_data.progress import no_stage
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


def _record(out: Path, fmt: str, source: Path, f: DatasetFile, counts: dict) -> None:
    info = {
        "format": fmt,
        "source": str(source),
        "source_content_digest": f.digest,
        "toolkit_version": __version__,
        "rows": counts,
    }
    (out / "export.json").write_text(json.dumps(info, indent=1, sort_keys=True) + "\n")


def export(path: Path, fmt: str, out: Path, *, force: bool = False, progress=None, stage=None) -> dict:
    """Export the dataset file ``path`` as ``fmt`` into the folder ``out``; returns rows per task/split.
    ``stage`` (``StageTimer.stage``) shows it as one progress bar over every row."""
    if fmt not in WRITERS:
        raise MyRMBError(f"unknown export format {fmt!r}; valid: {', '.join(FORMATS)}")
    module, extra = WRITERS[fmt]
    if extra is not None:
        require_extra(*extra, f"export --format {fmt}")
    writer = importlib.import_module(module).write
    path, out = Path(path), Path(out)
    with DatasetFile(path, complete=True) as f:
        total = sum(f.count(t) for t in f.tasks)
        with (
            (stage or no_stage)(f"export {fmt}", total) as step,
            atomic_folder(out, force, [path]) as tmp,
        ):
            counts = writer(f, tmp, progress or step)
            _record(tmp, fmt, path, f, counts)
    return counts
