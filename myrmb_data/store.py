"""The HDF5 files MyRMB writes, and their schema. This module is the only one that knows the layout.

A *references* file (``myrmb references``) holds clean reference samples only: one group per task
with one dataset per feature of ``myrmb_data.tasks`` plus the provenance (episode, step).
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from myrmb_data import __version__
from myrmb_data.errors import MyRMBError
from myrmb_data.fileio import atomic_target
from myrmb_data.sources.base import PROVENANCE, ReferenceBatch
from myrmb_data.tasks import task_spec

SCHEMA_VERSION = 1
KIND_REFERENCES = "myrmb-references"


def _create(group: h5py.Group, name: str, data: np.ndarray, per_sample: bool = True) -> None:
    chunks = None
    if per_sample and data.ndim >= 3 and len(data):  # images: one sample per chunk
        chunks = (1, *data.shape[1:])
    group.create_dataset(
        name,
        data=data,
        chunks=chunks,
        compression="gzip" if chunks else None,
        compression_opts=4 if chunks else None,
        track_times=False,
    )


def write_references(path: Path, batch: ReferenceBatch, attrs: dict, force: bool = False) -> None:
    """Write one task's reference samples to ``path`` atomically."""
    batch.check()
    with atomic_target(Path(path), force) as tmp, h5py.File(tmp, "w", track_order=True) as f:
        f.attrs["kind"] = KIND_REFERENCES
        f.attrs["schema_version"] = SCHEMA_VERSION
        f.attrs["toolkit_version"] = __version__
        for k, v in attrs.items():
            f.attrs[k] = json.dumps(v) if isinstance(v, (dict, list)) else v
        g = f.create_group(batch.task, track_order=True)
        g.attrs["count"] = len(batch)
        for feat in batch.spec.all_features:
            _create(g, feat.name, batch.arrays[feat.name])
        for key in PROVENANCE:
            if key in batch.provenance:
                _create(g, key, batch.provenance[key])


def read_references(path: Path) -> ReferenceBatch:
    """Read a references file back; a file of another kind or a damaged one is a MyRMBError."""
    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("kind") != KIND_REFERENCES:
                raise MyRMBError(f"{path}: not a MyRMB references file (kind={f.attrs.get('kind')!r})")
            version = int(f.attrs.get("schema_version", -1))
            if version != SCHEMA_VERSION:
                raise MyRMBError(f"{path}: schema version {version}, this toolkit reads {SCHEMA_VERSION}")
            (task,) = list(f.keys())
            spec = task_spec(task)
            g = f[task]
            arrays = {feat.name: g[feat.name][()] for feat in spec.all_features}
            prov = {k: g[k][()] for k in PROVENANCE if k in g}
    except OSError as exc:
        raise MyRMBError(f"{path}: cannot read HDF5 ({exc})") from None
    except KeyError as exc:
        raise MyRMBError(f"{path}: missing dataset {exc}") from None
    return ReferenceBatch(task, arrays, prov).check(str(path))
