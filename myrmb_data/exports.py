"""``myrmb export``: a build in the formats users already load.

- ``hf``: Parquet shards per task and split that Hugging Face ``datasets.load_dataset(DIR, "high")``
  loads, the views as ``Image`` features (PNG, lossless) and every other field of the file as a column
  (``images/side`` -> ``images.side``, ``params/jpeg_quality`` -> ``params.jpeg_quality``), with a
  README whose YAML ``configs:`` name the ``high`` and ``low`` configurations. Written with the
  ``datasets`` library itself (``Dataset.from_generator`` then ``to_parquet``), one row at a time.
- ``iqa-folder``: one PNG per view and sample under ``images/<task>/`` and a ``meta_info.csv`` in the
  KADID-10k / pyiqa convention (``ref_name, dist_name, score, ed, split, task, view, type, level,
  sample_id``), one row per distorted sample and view; ``score`` is the quality label ``q``.

Both stream from the file (memory does not grow with the dataset), are written into a temporary folder
beside ``DIR`` and renamed into place when complete, refuse an existing ``DIR`` without ``force``, and
record the source build's content digest in ``DIR/export.json``.
"""

from __future__ import annotations

import csv
import json
import shutil
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from myrmb_data import __version__
from myrmb_data.errors import MyRMBError, require_extra
from myrmb_data.fileio import atomic_folder
from myrmb_data.progress import no_stage
from myrmb_data.store import INDEX_COLUMNS, SPLITS, DatasetFile, fields
from myrmb_data.tasks import TASKS, task_spec

FORMATS = ("hf", "iqa-folder")
META_COLUMNS = ("ref_name", "dist_name", "score", "ed", "split", "task", "view", "type", "level", "sample_id")
BLOCK = 256  # rows read from the file at a time
SHARD_ROWS = 2000  # rows per Parquet file (about 200 MB of PNG views for the high level)


def png_bytes(rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise MyRMBError("PNG encoding failed")
    return buf.tobytes()


def column(path: str) -> str:
    return path.replace("/", ".")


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
    if fmt not in FORMATS:
        raise MyRMBError(f"unknown export format {fmt!r}; valid: {', '.join(FORMATS)}")
    if fmt == "hf":
        require_extra("datasets", "hf", "export --format hf")
    with DatasetFile(path, complete=True) as f:
        total = sum(f.count(t) for t in f.tasks)
        with (
            (stage or no_stage)(f"export {fmt}", total) as step,
            atomic_folder(out, force, [path]) as tmp,
        ):
            counts = (export_hf if fmt == "hf" else export_iqa_folder)(f, tmp, progress or step)
            _record(tmp, fmt, path, f, counts)
    return counts


# ---- Hugging Face -----------------------------------------------------------------------------------


def hf_features(task: str, params: tuple[str, ...]):
    """The ``datasets.Features`` of a task: the views as ``Image``, every other field by its dtype."""
    ds = require_extra("datasets", "hf", "export --format hf")
    out = {}
    for p, fld in fields(task, params):
        if p.startswith("images/"):
            out[column(p)] = ds.Image()
            continue
        kind = {"S": "string", "b": "bool"}.get(fld.dtype.kind, fld.dtype.name)
        value = ds.Value(kind)
        out[column(p)] = ds.Sequence(value, length=fld.shape[0]) if fld.shape else value
    return ds.Features(out)


def _hf_examples(path: str, task: str, split: str) -> Iterator[dict]:
    with DatasetFile(path) as f:
        names = f.fields(task)
        for block in f.blocks(task, names, f.rows(task, split), BLOCK):
            for i in range(len(block[names[0]])):
                row = {}
                for p in names:
                    v = block[p][i]
                    if p.startswith("images/"):
                        row[column(p)] = {"bytes": png_bytes(v), "path": None}
                    else:
                        row[column(p)] = v.tolist()
                yield row


def export_hf(f: DatasetFile, out: Path, progress=None) -> dict:
    ds = require_extra("datasets", "hf", "export --format hf")
    counts: dict = {}
    configs = []
    cache = out / ".cache"
    for task in TASKS:
        counts[task] = {}
        files = []
        splits = f.index(task)["split"].to_numpy()
        for split in SPLITS:
            n = int((splits == split).sum())
            counts[task][split] = n
            if not n:
                continue
            try:
                data = ds.Dataset.from_generator(
                    _hf_examples,
                    gen_kwargs={"path": str(f.path), "task": task, "split": split},
                    features=hf_features(task, f.params),
                    cache_dir=str(cache),
                    keep_in_memory=False,
                )
            except ds.exceptions.DatasetGenerationError as exc:
                if isinstance(exc.__cause__, MyRMBError):  # our reader's one line (a damaged chunk)
                    raise exc.__cause__ from None
                raise
            (out / task).mkdir(exist_ok=True)
            shards = -(-n // SHARD_ROWS)
            for i in range(shards):
                part = data.shard(shards, i, contiguous=True)
                part.to_parquet(str(out / task / f"{split}-{i:05d}-of-{shards:05d}.parquet"))
            files.append({"split": split, "path": f"{task}/{split}-*.parquet"})
            if progress:
                progress(n)
        configs.append(
            {
                "config_name": task,
                "data_files": files,
                **({"default": True} if task == next(iter(TASKS)) else {}),
            }
        )
    shutil.rmtree(cache, ignore_errors=True)
    (out / "README.md").write_text(_hf_card(f, configs))
    return counts


def _hf_card(f: DatasetFile, configs: list[dict]) -> str:
    lines = ["---", "configs:"]
    for c in configs:
        lines.append(f"- config_name: {c['config_name']}")
        if c.get("default"):
            lines.append("  default: true")
        lines.append("  data_files:")
        for d in c["data_files"]:
            lines += [f"  - split: {d['split']}", f"    path: {d['path']}"]
    lines += [
        "---",
        "",
        "# MyRMB",
        "",
        "Exported by `myrmb export --format hf` (toolkit "
        f"{__version__}) from a build with content digest `{f.digest}`.",
        'Load it with `datasets.load_dataset(PATH, "high")` or `"low"`; the views are `Image` features,',
        "`q` is the quality label (1 = harmless to the reference policy), `ed` the raw embedding distance.",
        "See the toolkit's DATASET_CARD.md for every field.",
        "`datasets` caches a local folder under its name: after exporting another build into a folder of",
        'the same name, load with `download_mode="force_redownload"` (or another `cache_dir`), or you get',
        "the old build's rows.",
        "",
    ]
    return "\n".join(lines)


# ---- KADID / pyiqa image folder ---------------------------------------------------------------------


def export_iqa_folder(f: DatasetFile, out: Path, progress=None) -> dict:
    counts: dict = {}
    with open(out / "meta_info.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(META_COLUMNS)
        for task in TASKS:
            views = task_spec(task).views
            folder = out / "images" / task
            folder.mkdir(parents=True)
            idx = f.index(task)
            ids = idx["sample_id"].to_numpy()
            ref_ids = {r: ids[row] for r, row in f.reference_rows(task).items()}
            counts[task] = {s: int((idx["split"] == s).sum()) for s in SPLITS}  # references too
            keys = [f"images/{v}" for v in views] + ["q", "ed", *INDEX_COLUMNS]
            for block in f.blocks(task, keys, np.arange(len(idx)), BLOCK):
                for i in range(len(block["level"])):
                    sid, lv = str(block["sample_id"][i]), int(block["level"][i])
                    for v in views:
                        (folder / f"{sid}_{v}.png").write_bytes(png_bytes(block[f"images/{v}"][i]))
                        if lv == 0:
                            continue
                        w.writerow(
                            (
                                f"images/{task}/{ref_ids[int(block['ref_id'][i])]}_{v}.png",
                                f"images/{task}/{sid}_{v}.png",
                                f"{float(block['q'][i]):.8g}",
                                f"{float(block['ed'][i]):.8g}",
                                str(block["split"][i]),
                                task,
                                v,
                                str(block["distortion"][i]),
                                lv,
                                sid,
                            )
                        )
                if progress:
                    progress(len(block["level"]))
    return counts
