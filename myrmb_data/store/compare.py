"""``myrmb compare A.h5 B.h5``: how far two builds are from each other, field by field (like ``h5diff``,
but knowing what a MyRMB file means).

For each task: whether the two files hold the same samples (ids, in order), which fields are byte-identical
(read and compared, never taken from the digests the files record),
and for the labels the largest absolute and relative difference of ED and q over the distorted rows and
their per-sample Spearman correlation. This is how a rebuild is checked against the published build, and
how two machines' builds are compared.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy import stats

from myrmb_data.core.progress import no_stage
from myrmb_data.store import DatasetFile

BLOCK_ROWS = 1024
LABELS = ("ed", "q")


def _same_bytes(fa: DatasetFile, fb: DatasetFile, task: str, key: str, n: int) -> bool:
    for lo in range(0, n, BLOCK_ROWS):
        hi = min(n, lo + BLOCK_ROWS)
        a = fa.block(task, [key], lo, hi, raw=True)[key]
        b = fb.block(task, [key], lo, hi, raw=True)[key]
        if a.dtype != b.dtype or a.shape != b.shape or a.tobytes() != b.tobytes():
            return False
    return True


def label_agreement(a: np.ndarray, b: np.ndarray) -> dict:
    """Largest absolute and relative difference and the Spearman correlation of two label columns."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    diff = np.abs(a - b)
    scale = np.maximum(np.abs(a), np.abs(b))
    rel = np.divide(diff, scale, out=np.zeros_like(diff), where=scale > 0)
    rho = float(stats.spearmanr(a, b).statistic) if len(a) > 1 and np.ptp(a) and np.ptp(b) else None
    return {
        "max_abs_diff": float(diff.max(initial=0.0)),
        "max_rel_diff": float(rel.max(initial=0.0)),
        "spearman": rho,
    }


def compare(a: Path, b: Path, stage=None) -> dict:
    """The comparison of builds ``a`` and ``b`` (both complete dataset files)."""
    stage = stage or no_stage
    with DatasetFile(a, complete=True) as fa, DatasetFile(b, complete=True) as fb:
        out: dict = {"a": str(a), "b": str(b), "digests": [fa.digest, fb.digest], "tasks": {}}
        for task in dict.fromkeys([*fa.tasks, *fb.tasks]):
            if task not in fa.tasks or task not in fb.tasks:
                out["tasks"][task] = {"only_in": str(a if task in fa.tasks else b)}
                continue
            ia, ib = fa.index(task), fb.index(task)
            rep: dict = {"rows": [len(ia), len(ib)]}
            rep["same_samples"] = len(ia) == len(ib) and bool((ia["sample_id"] == ib["sample_id"]).all())
            out["tasks"][task] = rep
            if not rep["same_samples"]:
                continue
            keys = [k for k in fa.fields(task) if k in set(fb.fields(task))]
            rep["fields_only_in_one"] = sorted(set(fa.fields(task)) ^ set(fb.fields(task)))
            with stage(f"compare {task}", len(keys)) as step:
                same = {}
                for k in keys:
                    same[k] = _same_bytes(fa, fb, task, k, len(ia))
                    step(1)
            rep["identical_fields"] = [k for k in keys if same[k]]
            rep["different_fields"] = [k for k in keys if not same[k]]
            distorted = np.flatnonzero(ia["level"].to_numpy() > 0)
            rep["labels"] = {
                k: label_agreement(fa.column(task, k, distorted), fb.column(task, k, distorted))
                for k in LABELS
            }
    # from the bytes compared, never from the digests the files record (whoever edits one can keep them)
    out["identical"] = all(
        t.get("same_samples") and not t["fields_only_in_one"] and not t["different_fields"]
        for t in out["tasks"].values()
    )
    return out


def format_compare(rep: dict) -> list[str]:
    """``compare``'s report as the lines ``myrmb compare`` prints."""
    da, db = rep["digests"]
    lines = [
        f"{rep['a']}: digest {da[:16]}",
        f"{rep['b']}: digest {db[:16]}",
        "identical content (every field compared byte for byte)"
        if rep["identical"]
        else "the contents differ",
    ]
    if not rep["identical"] and da == db:
        lines.append(
            "  though both record the same digest: a file was changed after it was written "
            "(myrmb validate FILE says which)"
        )
    for task, t in rep["tasks"].items():
        if "only_in" in t:
            lines.append(f"{task}: only in {t['only_in']}")
            continue
        if not t["same_samples"]:
            lines.append(f"{task}: different samples ({t['rows'][0]} and {t['rows'][1]} rows, or other ids)")
            continue
        n_same, n_diff = len(t["identical_fields"]), len(t["different_fields"])
        head = f"{task}: {t['rows'][0]} rows; {n_same} fields byte-identical, {n_diff} differ"
        lines.append(head + (f" ({', '.join(t['different_fields'])})" if n_diff else ""))
        for k, m in t["labels"].items():
            rho = "undefined" if m["spearman"] is None else f"{m['spearman']:.7f}"
            lines.append(
                f"  {k} (distorted rows): max |diff| {m['max_abs_diff']:.3g}, max relative "
                f"{m['max_rel_diff']:.3g}, Spearman {rho}"
            )
    return lines
