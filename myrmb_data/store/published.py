"""Published builds: what this project vouches a rebuild must hold, without the build itself.

A build splits in two (``schema.Field.judged``): its *data* (images, states, ids, splits, distortion
parameters), the same bytes on every machine, and its *labels* (every field the judges compute: ``ed``,
``q``, each judge's ED and the judge's decisions), whose last bits depend on the kernels that computed
the embeddings. A published record holds the build's content digest, a digest of its data and of each
data field, and every label per sample (``<digest16>-<task>.csv.gz``, a few MB), so ``myrmb validate
--expect DIGEST`` checks a rebuild anywhere: data byte for byte, labels within ``LABEL_TOLERANCE`` of
each field's largest value, and says which part differs and by how much.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import h5py
import numpy as np

from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.fileio import atomic_target, check_folder, file_sha256, read_json
from myrmb_data.store import integrity
from myrmb_data.store.integrity import file_judges, file_params
from myrmb_data.store.schema import KIND_DATASET, fields
from myrmb_data.tasks import TASKS

PUBLISHED_DIR = Path(__file__).resolve().parent / "published_builds"
FOLDER_VARIABLE = "MYRMB_PUBLISHED"  # a folder of more published records (one's own builds')
RECORD_FORMAT = "myrmb-published-build/1"
# A label may differ from the published one by this share of its field's largest value in the task (q:
# of 1). fp32 embeddings summed in another order (another thread count, batch or CPU) moved ED by at
# most a few 1e-7 of its largest value on the CPUs measured (docs/reproducibility.md).
LABEL_TOLERANCE = 1e-5


def judged_paths(f: h5py.File) -> set[str]:
    """``task/field`` of every field of ``f`` that the judges compute."""
    params, judges = file_params(f), file_judges(f)
    return {f"{t}/{p}" for t in TASKS if t in f for p, field in fields(t, params, judges) if field.judged}


def field_digests(f: h5py.File, progress=None) -> dict[str, str]:
    """SHA-256 of each dataset of ``f`` (path, dtype, shape and values, as ``content_digest`` hashes it)."""
    out: dict[str, str] = {}
    integrity.content_digest(f, progress=progress, per_field=out)
    return out


def data_digest(digests: dict[str, str], judged: set[str]) -> str:
    """One digest of every field that is not a label."""
    h = hashlib.sha256()
    for name in sorted(set(digests) - judged):
        h.update(f"{name} {digests[name]}\n".encode())
    return h.hexdigest()


def records() -> dict[str, dict]:
    """The published builds with labels, by full content digest."""
    out = {}
    extra = [Path(os.environ[FOLDER_VARIABLE])] if os.environ.get(FOLDER_VARIABLE) else []
    for path in sorted(p for d in [PUBLISHED_DIR, *extra] for p in d.glob("*.json")):
        rec = read_json(path, "published build record")
        if (
            not isinstance(rec, dict)
            or rec.get("format") != RECORD_FORMAT
            or not isinstance(rec.get("content_digest"), str)
        ):
            raise MyRMBError(f"{path}: not a published build record ({RECORD_FORMAT})")
        out[rec["content_digest"]] = {**rec, "_dir": str(path.parent)}
    return out


def find(expect: str) -> dict | None:
    """The published record whose digest starts with ``expect`` (16+ hex digits), if any."""
    return next((r for d, r in records().items() if d.startswith(expect)), None)


def _label_columns(g: h5py.Group, paths: list[str]) -> dict[str, np.ndarray]:
    """Each judged field of a task group as flat columns (``policy_action.0`` ... for a vector)."""
    cols = {}
    for p in paths:
        a = g[p][()]
        if a.dtype.kind == "f":  # written as the float64 it equals exactly, so the text reads back to the bit
            a = a.astype(np.float64)
        if a.ndim == 1:
            cols[p] = a
        else:
            for k in range(a.shape[1]):
                cols[f"{p}.{k}"] = a[:, k]
    return cols


def publish(path: Path, out_dir: Path, description: str, force: bool = False) -> dict:
    """Write the published record of the (validated) build ``path`` into ``out_dir``; returns it."""
    import pandas as pd

    summary = integrity.validate(path)
    digest = summary["content_digest"]
    name = digest[:16]
    # every output refused before any is written, so a refusal leaves no half-published record
    check_folder(out_dir, [f"{name}.json", *(f"{name}-{task}.csv.gz" for task in TASKS)], force, [path])
    with integrity.open_file(path, KIND_DATASET) as f:
        judged = judged_paths(f)
        digests = field_digests(f)
        files = {}
        for task in TASKS:
            g = f[task]
            paths = sorted(p.split("/", 1)[1] for p in judged if p.startswith(f"{task}/"))
            cols = {"sample_id": g["sample_id"][()].astype(str), **_label_columns(g, paths)}
            target = out_dir / f"{name}-{task}.csv.gz"
            with atomic_target(target, force) as tmp:
                pd.DataFrame(cols).to_csv(tmp, index=False, compression={"method": "gzip", "mtime": 0})
            files[task] = {"file": target.name, "sha256": file_sha256(target), "rows": len(g["level"])}
    record = {
        "format": RECORD_FORMAT,
        "content_digest": digest,
        "description": description,
        "data_digest": data_digest(digests, judged),
        "data_fields": {k: v for k, v in sorted(digests.items()) if k not in judged},
        "labels": files,
        "label_tolerance": LABEL_TOLERANCE,
    }
    target = out_dir / f"{name}.json"
    with atomic_target(target, force) as tmp:
        tmp.write_text(json.dumps(record, indent=1) + "\n")
    return record


def check(path: Path, record: dict, stage=None) -> dict:
    """Compare the build ``path`` with a published ``record``: its data byte for byte, its labels within
    the record's tolerance. Raises MyRMBError naming what differs; returns the largest deviations."""
    with integrity.open_file(path, KIND_DATASET) as f:
        if stage is None:
            digests = field_digests(f)
        else:
            with stage(f"field digests {Path(path).name} (MiB)", integrity.content_mib(f)) as step:
                digests = field_digests(f, progress=step)
        judged = judged_paths(f)
        want = record["data_fields"]
        differ = sorted(k for k in set(want) | (set(digests) - judged) if digests.get(k) != want.get(k))
        if differ:
            more = f" (and {len(differ) - 1} more)" if len(differ) > 1 else ""
            raise MyRMBError(
                f"{path}: not the published build {record['content_digest'][:16]}: its data differ, "
                f"{differ[0]}{more} (images and every field but the labels must be the same bytes)"
            )
        deviations = {task: _check_labels(path, f[task], task, record) for task in TASKS}
    return {
        "data_digest": record["data_digest"],
        "deviations": deviations,
        "tolerance": record["label_tolerance"],
    }


def _check_labels(path: Path, g: h5py.Group, task: str, record: dict) -> dict[str, float]:
    """The largest deviation of each label column of ``task`` from the published one, as a share of its
    largest published value (discrete columns: the share of rows that differ)."""
    import pandas as pd

    meta = record["labels"][task]
    csv = Path(record["_dir"]) / meta["file"]
    if file_sha256(csv) != meta["sha256"]:
        raise MyRMBError(f"{csv}: not the sha256 its record pins (the published labels were altered)")
    pub = pd.read_csv(csv, dtype={"sample_id": str})
    if not np.array_equal(pub["sample_id"].to_numpy(), g["sample_id"][()].astype(str)):
        raise MyRMBError(f"{path}: {task}'s sample ids are not the published build's (in order)")
    tol = float(record["label_tolerance"])
    judged = [p for p, field in fields(task, file_params(g.file), file_judges(g.file)) if field.judged]
    ours = _label_columns(g, judged)
    if set(ours) != set(pub.columns) - {"sample_id"}:
        raise MyRMBError(f"{path}: {task}'s label fields are not the published build's")
    out = {}
    for col, a in ours.items():
        b = pub[col].to_numpy()
        if a.dtype.kind == "f":
            scale = float(np.max(np.abs(b))) or 1.0
            dev = float(np.max(np.abs(a - b)) / scale) if len(b) else 0.0
            bad = not np.isfinite(dev) or dev > tol
        else:
            dev = float(np.mean(a.astype(np.int64) != b.astype(np.int64))) if len(b) else 0.0
            bad = dev > 0
        if bad:
            raise MyRMBError(
                f"{path}: {task}/{col} deviates from the published labels by {dev:.3g} "
                f"{'of its largest value' if a.dtype.kind == 'f' else 'of the rows'} (tolerance "
                f"{tol if a.dtype.kind == 'f' else 0:g}); the data are the published build's"
            )
        out[col] = dev
    return out


def validate(path: Path, stage=None, expect: str | None = None) -> dict:
    """``integrity.validate``, and with ``expect`` naming a published build with labels, a file whose
    digest differs passes where its data are that build's and its labels within tolerance
    (``summary["published"]`` has the deviations). A published digest vouches for its exact bytes."""
    path = Path(path)
    want = integrity.expected_digest(expect) if expect is not None else None
    record = find(want) if want is not None else None
    if record is None:
        summary = integrity.validate(path, stage, expect)
        if summary["trusted"] is None and summary["content_digest"] in records():
            summary["trusted"] = records()[summary["content_digest"]]["description"]
        return summary
    summary = integrity.validate(path, stage)
    if summary["content_digest"].startswith(want):
        summary["trusted"] = f"the expected digest {want[:16]}..."
        return summary
    rep = check(path, record, stage)
    worst = max((d for task in rep["deviations"].values() for d in task.values()), default=0.0)
    summary["trusted"] = (
        f"the published build {want[:16]}...: data identical, labels within {rep['tolerance']:g} of it "
        f"(largest deviation {worst:.2g})"
    )
    summary["published"] = rep
    return summary
