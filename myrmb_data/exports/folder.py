"""``export --format iqa-folder``: one folder per task, ``<out>/<task>/``, as IQA code reads a dataset
(each task's q is normalised within the task, as the benchmark scores it, so the tasks stay apart):

- ``images/``: one PNG per view and sample, named as KADID-10k names its images: a reference view is
  ``R<ref>-<view>.png``, its distorted versions ``R<ref>-<view>_<type>_<level>.png`` (two digits each;
  ``type`` numbers the build's distortion types in their order, spelled out in each row's ``type``), so
  a loader that takes the reference from the name's first part (before ``_``) finds it;
- ``meta_info.csv``: pyiqa's full-reference form (``GeneralFRDataset``: ``ref_name, dist_name, score``
  first), distorted samples only;
- ``meta_info_nr.csv``: pyiqa's no-reference form (``GeneralNRDataset``: ``dist_name, score`` first),
  references included (their ``score`` is 1);
- ``dmos.csv``: KADID-10k's (``dist_img, ref_img, dmos, var`` first, names relative to ``images/``),
  distorted samples only; ``var`` is the variance over the panel's judges of each judge's own q (its ED
  normalised as q is), as KADID's is over its raters; 0 with one judge.

Every file has one row per sample and view, with ``split`` (``train``/``val``/``test``: pyiqa's
``split_index: split`` with its ``phase``), ``view`` and ``sample_id`` columns: a benchmark score pools
a sample's views (their mean) before it is ranked. Paths in the two ``meta_info`` files are relative to
the task's folder (pyiqa's ``dataroot_target``); ``score`` and ``dmos`` are q (higher is better).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from myrmb_data.core.errors import MyRMBError
from myrmb_data.exports import BLOCK, file_name, png_bytes
from myrmb_data.store import INDEX_COLUMNS, JUDGE_PREFIX, SPLITS, DatasetFile, q_from_ed
from myrmb_data.tasks import TASKS, task_spec

_DETAIL = ("ed", "split", "view", "type", "level", "sample_id")
META_COLUMNS = ("ref_name", "dist_name", "score", *_DETAIL)
NR_COLUMNS = ("dist_name", "score", *_DETAIL)
KADID_COLUMNS = ("dist_img", "ref_img", "dmos", "var", "split", "view", "type", "level", "sample_id")


def judge_variance(f: DatasetFile, task: str) -> np.ndarray:
    """Per row, the variance over the panel's judges of each judge's q (zeros for one judge)."""
    if f.judges < 2:
        return np.zeros(f.count(task))
    qs = [q_from_ed(f.column(task, f"{JUDGE_PREFIX}{j}"))[0] for j in range(f.judges)]
    return np.stack(qs, axis=1).var(axis=1)


def image_names(f: DatasetFile, task: str, view: str) -> np.ndarray:
    """Each row's KADID-style file name for ``view`` (the module doc); two rows with one name (one
    reference distorted twice alike) are refused: the name would not say which."""
    idx = f.index(task)
    view = file_name(view, f"{f.path}: view")
    types = {t: i for i, t in enumerate(dict.fromkeys(idx.loc[idx["level"] > 0, "distortion"]), 1)}
    names = [
        f"R{r:05d}-{view}.png" if lv == 0 else f"R{r:05d}-{view}_{types[t]:02d}_{lv:02d}.png"
        for r, t, lv in zip(idx["ref_id"].astype(int), idx["distortion"], idx["level"].astype(int))
    ]
    if len(set(names)) != len(names):
        raise MyRMBError(
            f"{f.path}: a {task}-level reference holds two samples of one type and level; the iqa-folder "
            "export names each by reference, type and level"
        )
    return np.array(names)


def write(f: DatasetFile, out: Path, progress=None) -> dict:
    counts: dict = {}
    # every task's names and judge variance first: a file that cannot give them is refused before a write
    plan = {t: ({v: image_names(f, t, v) for v in task_spec(t).views}, judge_variance(f, t)) for t in TASKS}
    for task, (names, spread) in plan.items():
        idx = f.index(task)
        counts[task] = {s: int((idx["split"] == s).sum()) for s in SPLITS}  # references too
        _write_task(f, task, out / task, names, spread, progress)
    return counts


def _write_task(f: DatasetFile, task: str, out: Path, names: dict, spread: np.ndarray, progress) -> None:
    views = task_spec(task).views
    (out / "images").mkdir(parents=True)
    ref_row = f.reference_rows(task)
    idx = f.index(task)
    keys = [f"images/{v}" for v in views] + ["q", "ed", *INDEX_COLUMNS]
    with (
        open(out / "meta_info.csv", "w", newline="") as fr,
        open(out / "meta_info_nr.csv", "w", newline="") as nr,
        open(out / "dmos.csv", "w", newline="") as kadid,
    ):
        w_fr, w_nr, w_kadid = csv.writer(fr), csv.writer(nr), csv.writer(kadid)
        w_fr.writerow(META_COLUMNS)
        w_nr.writerow(NR_COLUMNS)
        w_kadid.writerow(KADID_COLUMNS)
        for a, block in zip(range(0, len(idx), BLOCK), f.blocks(task, keys, np.arange(len(idx)), BLOCK)):
            for i in range(len(block["level"])):
                row, lv = a + i, int(block["level"][i])
                sid = file_name(str(block["sample_id"][i]), f"{f.path}: sample id")
                q, split, kind = (
                    f"{float(block['q'][i]):.8g}",
                    str(block["split"][i]),
                    str(block["distortion"][i]),
                )
                ref = ref_row[int(block["ref_id"][i])]
                for v in views:
                    name = names[v][row]
                    (out / "images" / name).write_bytes(png_bytes(block[f"images/{v}"][i]))
                    detail = (f"{float(block['ed'][i]):.8g}", split, v, kind, lv, sid)
                    w_nr.writerow((f"images/{name}", q, *detail))
                    if lv == 0:
                        continue
                    w_fr.writerow((f"images/{names[v][ref]}", f"images/{name}", q, *detail))
                    var = f"{spread[row]:.8g}"
                    w_kadid.writerow((name, names[v][ref], q, var, split, v, kind, lv, sid))
            if progress:
                progress(len(block["level"]))
