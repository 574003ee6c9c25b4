"""Writing MyRMB files: references files whole, dataset files row block by row block through a temporary
name (``DatasetWriter``), and the normalisation of ED into q once every row is written."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from myrmb_data import __version__
from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.fileio import atomic_target
from myrmb_data.core.progress import no_stage
from myrmb_data.sources.base import PROVENANCE, ReferenceBatch
from myrmb_data.store.integrity import attrs_digest, content_digest
from myrmb_data.store.schema import (
    COMPRESSIONS,
    DEFAULT_COMPRESSION,
    DEFAULT_PARAMS,
    JUDGE_PREFIX,
    KIND_DATASET,
    KIND_REFERENCES,
    SCHEMA_VERSION,
    fields,
    panel_ed,
    params_of,
    q_from_ed,
)


def _create(group: h5py.Group, name: str, data: np.ndarray) -> None:
    chunks = (1, *data.shape[1:]) if data.ndim >= 3 and len(data) else None
    group.create_dataset(
        name, data=data, chunks=chunks, track_times=False, **(COMPRESSIONS["gzip"] if chunks else {})
    )


def _set_attrs(obj, attrs: dict) -> None:
    for k, v in attrs.items():
        obj.attrs[k] = json.dumps(v, sort_keys=True) if isinstance(v, (dict, list, tuple)) else v


def write_references(path: Path, batch: ReferenceBatch, attrs: dict, force: bool = False) -> None:
    """Write one task's reference samples to ``path`` atomically."""
    batch.check()
    with atomic_target(Path(path), force) as tmp, h5py.File(tmp, "w", track_order=True) as f:
        _set_attrs(
            f,
            {
                "kind": KIND_REFERENCES,
                "schema_version": SCHEMA_VERSION,
                "toolkit_version": __version__,
                **attrs,
            },
        )
        g = f.create_group(batch.task, track_order=True)
        g.attrs["count"] = len(batch)
        for feat in batch.spec.all_features:
            _create(g, feat.name, batch.arrays[feat.name])
        for key in PROVENANCE:
            if key in batch.provenance:
                _create(g, key, batch.provenance[key])


class DatasetWriter:
    """Creates a dataset file with every field at its final size, writes rows in slices, and finishes
    it (q normalised, digests, ``complete``). Use as a context manager around ``fileio.atomic_target``'s
    temporary path: ``with DatasetWriter(tmp, counts, attrs) as w: w.write(...); w.finish()``."""

    def __init__(
        self,
        path: Path,
        counts: dict[str, int],
        attrs: dict,
        compression: str = DEFAULT_COMPRESSION,
        kind: str = KIND_DATASET,
    ) -> None:
        if compression not in COMPRESSIONS:
            raise MyRMBError(f"unknown compression {compression!r}; valid: {', '.join(COMPRESSIONS)}")
        self.f = h5py.File(path, "w", track_order=True)
        table = attrs.get("distortion_params")  # type -> parameter names, from build_attrs
        self.params = params_of(table) if table else DEFAULT_PARAMS
        self.judges = int(attrs.get("judges", 1))
        try:
            self._create(counts, attrs, compression, kind)
        except BaseException:
            self.f.close()  # the caller's atomic_target removes the file; no handle outlives it
            raise

    def _create(self, counts: dict[str, int], attrs: dict, compression: str, kind: str) -> None:
        f = self.f
        _set_attrs(
            f,
            {
                "kind": kind,
                "schema_version": SCHEMA_VERSION,
                "toolkit_version": __version__,
                "complete": False,
                **attrs,
            },
        )
        for task, n in counts.items():
            g = f.create_group(task, track_order=True)
            g.attrs["count"] = n
            for path, field in fields(task, self.params, self.judges):
                shape = (n, *field.shape)
                per_row = int(np.prod(field.shape, dtype=np.int64)) * field.dtype.itemsize
                if not n:  # a shard may hold no rows of a task: an empty dataset takes no chunks
                    kw = {}
                elif per_row >= 10_000:  # images: one row per chunk
                    kw = {"chunks": (1, *field.shape), **COMPRESSIONS[compression]}
                else:
                    kw = {"chunks": (min(n, 4096), *field.shape)}
                fill = np.nan if field.nullable else None
                g.create_dataset(
                    path, shape=shape, dtype=field.dtype, track_times=False, fillvalue=fill, **kw
                )

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.f.close()

    def write(self, task: str, start: int, rows: dict[str, np.ndarray]) -> None:
        g = self.f[task]
        n = None
        for path, field in fields(task, self.params, self.judges):
            if path not in rows:
                if field.nullable:
                    continue
                raise KeyError(f"row block is missing {task}/{path}")
            data = rows[path]
            n = len(data) if n is None else n
            if len(data) != n:
                raise ValueError(f"{task}/{path}: {len(data)} rows, expected {n}")
            g[path][start : start + n] = data.astype(field.dtype, copy=False)

    def finish(self, normalise: bool = True, timer=None) -> str:
        """The last step of every build and merge (a shard keeps raw ``ed`` and skips ``normalise``):
        q from ed, the content digest, ``complete``, then the attribute digest over all of it. Returns
        the content digest."""
        stage = timer.stage if timer is not None else no_stage
        if normalise and self.judges > 1:
            with stage("panel ED"):
                panel_labels(self.f, self.judges)
        if normalise:
            with stage("normalise q"):
                self.f.attrs["ed_range"] = json.dumps(normalise_q(self.f))
        with stage("content digest"):
            digest = content_digest(self.f)
        self.f.attrs["content_digest"] = digest
        self.f.attrs["complete"] = True
        self.f.attrs["attrs_digest"] = attrs_digest(self.f)
        return digest


def panel_labels(f: h5py.File, judges: int) -> None:
    """``ed`` of every task from its judges' (``panel_ed``), once every row is written: the judges'
    scales come from all of the task's distorted rows."""
    for task in f:
        g = f[task]
        eds = np.stack([g[f"{JUDGE_PREFIX}{j}"][()] for j in range(judges)], axis=1)
        g["ed"][()] = panel_ed(eds, g["level"][()] > 0).astype(np.float32)


def normalise_q(f: h5py.File) -> dict[str, tuple[float, float]]:
    """q from ed over each task's rows (``q_from_ed``), stored as float32; returns (min, max) per task."""
    out = {}
    for task in f:
        q, lo, hi = q_from_ed(f[task]["ed"][()])
        f[task]["q"][()] = q.astype(np.float32)
        f[task].attrs["ed_min"], f[task].attrs["ed_max"] = lo, hi
        out[task] = (lo, hi)
    return out
