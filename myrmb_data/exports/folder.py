"""``export --format iqa-folder``: one PNG per view and sample under ``images/<task>/``, and three index
files in the layouts IQA code already reads (one row per sample and view):

- ``meta_info.csv``: pyiqa's full-reference form (``GeneralFRDataset``: ``ref_name, dist_name, score``
  first), distorted samples only;
- ``meta_info_nr.csv``: pyiqa's no-reference form (``GeneralNRDataset``: ``dist_name, score`` first),
  references included (their ``score`` is 1);
- ``dmos.csv``: KADID-10k's (``dist_img, ref_img, dmos, var``, names relative to ``images/``), distorted
  samples only; ``var`` is the variance over the panel's judges of each judge's own q (its ED
  normalised as q is), as KADID's is over its raters; 0 with one judge.

Paths in the two ``meta_info`` files are relative to the export folder (pyiqa's ``dataroot_target``);
``score`` and ``dmos`` are the quality label ``q`` (higher is better); each file has a ``split`` column
(``train``/``val``/``test``: pyiqa's ``split_index: split`` with its ``phase``).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from myrmb_data.exports import BLOCK, file_name, png_bytes
from myrmb_data.store import INDEX_COLUMNS, JUDGE_PREFIX, SPLITS, DatasetFile, q_from_ed
from myrmb_data.tasks import TASKS, task_spec

_DETAIL = ("ed", "split", "task", "view", "type", "level", "sample_id")
META_COLUMNS = ("ref_name", "dist_name", "score", *_DETAIL)
NR_COLUMNS = ("dist_name", "score", *_DETAIL)
KADID_COLUMNS = ("dist_img", "ref_img", "dmos", "var")


def judge_variance(f: DatasetFile, task: str) -> np.ndarray:
    """Per row, the variance over the panel's judges of each judge's q (zeros for one judge)."""
    if f.judges < 2:
        return np.zeros(f.count(task))
    qs = [q_from_ed(f.column(task, f"{JUDGE_PREFIX}{j}"))[0] for j in range(f.judges)]
    return np.stack(qs, axis=1).var(axis=1)


def write(f: DatasetFile, out: Path, progress=None) -> dict:
    counts: dict = {}
    with (
        open(out / "meta_info.csv", "w", newline="") as fr,
        open(out / "meta_info_nr.csv", "w", newline="") as nr,
        open(out / "dmos.csv", "w", newline="") as kadid,
    ):
        w_fr, w_nr, w_kadid = csv.writer(fr), csv.writer(nr), csv.writer(kadid)
        w_fr.writerow(META_COLUMNS)
        w_nr.writerow(NR_COLUMNS)
        w_kadid.writerow(KADID_COLUMNS)
        for task in TASKS:
            views = task_spec(task).views
            (out / "images" / task).mkdir(parents=True)
            idx = f.index(task)
            ids = idx["sample_id"].to_numpy()
            ref_ids = {r: ids[row] for r, row in f.reference_rows(task).items()}
            counts[task] = {s: int((idx["split"] == s).sum()) for s in SPLITS}  # references too
            spread = judge_variance(f, task)
            keys = [f"images/{v}" for v in views] + ["q", "ed", *INDEX_COLUMNS]
            for a, block in zip(range(0, len(idx), BLOCK), f.blocks(task, keys, np.arange(len(idx)), BLOCK)):
                block["row"] = np.arange(a, a + len(block["level"]))
                for i in range(len(block["level"])):
                    sid, lv = (
                        file_name(str(block["sample_id"][i]), f"{f.path}: sample id"),
                        int(block["level"][i]),
                    )
                    ref_sid = ref_ids[int(block["ref_id"][i])]
                    q = f"{float(block['q'][i]):.8g}"
                    for v in views:
                        name = f"{task}/{sid}_{v}.png"
                        (out / "images" / name).write_bytes(png_bytes(block[f"images/{v}"][i]))
                        detail = (
                            f"{float(block['ed'][i]):.8g}",
                            str(block["split"][i]),
                            task,
                            v,
                            str(block["distortion"][i]),
                            lv,
                            sid,
                        )
                        w_nr.writerow((f"images/{name}", q, *detail))
                        if lv == 0:
                            continue
                        ref_name = f"{task}/{file_name(ref_sid, f'{f.path}: sample id')}_{v}.png"
                        w_fr.writerow((f"images/{ref_name}", f"images/{name}", q, *detail))
                        w_kadid.writerow((name, ref_name, q, f"{spread[int(block['row'][i])]:.8g}"))
                if progress:
                    progress(len(block["level"]))
    return counts
