"""The HDF5 files MyRMB writes, and their schema. This module is the only one that knows the layout.

Two kinds of file:

- a *references* file (``myrmb references``): clean samples only, one group per task;
- a *dataset* file (``myrmb build-dataset``): per task group ``high`` and ``low``, N rows each (every
  reference followed by its distorted versions), one HDF5 dataset per field of ``fields(task)``.

``FIELDS`` is the single table of dataset fields: the writer, ``validate``, the PyTorch Dataset and
DATASET_CARD.md all read it.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import h5py
import numpy as np

from myrmb_data import __version__
from myrmb_data.distortions import BUILTIN_TYPES, param_names
from myrmb_data.errors import MyRMBError
from myrmb_data.fileio import atomic_target, require_file
from myrmb_data.progress import no_stage
from myrmb_data.sources.base import PROVENANCE, ReferenceBatch
from myrmb_data.tasks import TASKS, task_spec

if TYPE_CHECKING:
    import pandas as pd

SCHEMA_VERSION = 1
KIND_REFERENCES = "myrmb-references"
KIND_DATASET = "myrmb-dataset"
KIND_SHARD = "myrmb-shard"  # a dataset file of one reference range, raw ed, q not yet normalised
DISTORTION_NONE = "none"
MIB = 1 << 20
SPLITS = ("train", "val", "test")
# The parameters of a file built before files recorded theirs (``distortion_params``): the built-ins'.
DEFAULT_PARAMS = param_names(BUILTIN_TYPES)
# Image compression (benchmarks/store.py, 128x128 views, one per chunk): none reads ~57k img/s at 1.0 of raw
# size; lzf ~8k img/s at 0.60 but its output is not byte-stable between runs (liblzf leaves its hash table
# uninitialised); gzip-1 ~4.5k img/s at 0.48, byte-stable. The default keeps files byte-identical and
# reads fastest; `--compression gzip` halves the file.
COMPRESSIONS = {
    "none": {},
    "gzip": {"compression": "gzip", "compression_opts": 1},
    "lzf": {"compression": "lzf"},
}
DEFAULT_COMPRESSION = "none"
STRING = {"sample_id": 32, "distortion": 8, "split": 8}


@dataclass(frozen=True)
class Field:
    path: str  # inside the task group
    dtype: np.dtype
    shape: tuple[int, ...]  # per row
    description: str
    tasks: tuple[str, ...] = ("high", "low")
    nullable: bool = False  # NaN allowed (parameters a distortion did not use; q in an un-merged shard)


def _f(path, dtype, shape, description, tasks=("high", "low"), nullable=False) -> Field:
    return Field(path, np.dtype(dtype), shape, description, tasks, nullable)


def _build_fields() -> tuple[Field, ...]:
    out: list[Field] = []
    for name, spec in TASKS.items():
        for feat in spec.all_features:
            out.append(Field(feat.name, feat.dtype, feat.shape, feat.description, (name,)))
    merged: dict[str, Field] = {}
    for f in out:  # features common to both tasks (z, shared views) become one field
        if f.path in merged:
            merged[f.path] = Field(f.path, f.dtype, f.shape, f.description, merged[f.path].tasks + f.tasks)
        else:
            merged[f.path] = f
    rest = [
        _f("sample_id", f"S{STRING['sample_id']}", (), "unique, stable id: task-ref-type-level"),
        _f("ref_id", np.int32, (), "reference index within the task"),
        _f("distortion", f"S{STRING['distortion']}", (), "none, agn, gb, mb, jpeg or md"),
        _f("level", np.int8, (), "distortion level 1..5; 0 for references"),
        _f(
            "ed",
            np.float32,
            (),
            "Euclidean distance between the frozen policy's embeddings of the "
            "reference and this sample; 0 for references",
        ),
        _f("q", np.float32, (), "normalised quality (max - ed) / (max - min) over the task", nullable=True),
        _f("split", f"S{STRING['split']}", (), "train, val or test, by reference"),
        _f("episode", np.int32, (), "source episode the reference came from"),
        _f("step", np.int32, (), "step within that episode"),
        _f("high_policy_skill", np.int8, (), "frozen policy's predicted skill", ("high",)),
        _f("high_policy_correct", np.bool_, (), "predicted skill equals the expert's", ("high",)),
        _f("low_policy_action", np.float32, (4,), "frozen policy's action mean tanh(mu)", ("low",)),
        _f("low_policy_mae", np.float32, (), "mean absolute error of the policy's action", ("low",)),
    ]
    return tuple(merged.values()) + tuple(rest)


def param_fields(params: tuple[str, ...]) -> tuple[Field, ...]:
    """``params/<name>`` for each distortion parameter a build records."""
    return tuple(
        _f(f"params/{p}", np.float32, (), f"distortion parameter {p}; NaN if unused", nullable=True)
        for p in params
    )


_BASE_FIELDS = _build_fields()
FIELDS: tuple[Field, ...] = _BASE_FIELDS + param_fields(DEFAULT_PARAMS)  # a build of the built-in types
# The policy fields are stored as <task>/policy_skill etc.; the prefix only keeps FIELDS flat.
_POLICY_PREFIX = {"high": "high_", "low": "low_"}


def stored_path(field: Field, task: str) -> str:
    prefix = _POLICY_PREFIX[task]
    return field.path[len(prefix) :] if field.path.startswith(prefix) else field.path


def fields(task: str, params: tuple[str, ...] = DEFAULT_PARAMS) -> list[tuple[str, Field]]:
    """(path inside the task group, field) for every field of ``task``; ``params`` are the distortion
    parameters of the build (``file_params`` of a file, ``distortions.param_names(types)`` of a preset)."""
    task_spec(task)
    return [(stored_path(f, task), f) for f in _BASE_FIELDS + param_fields(tuple(params)) if task in f.tasks]


def file_params(f: h5py.File) -> tuple[str, ...]:
    """The distortion parameters a file records: from its ``distortion_params`` attribute (type ->
    names), or the built-ins' for files written before it existed."""
    table = attr(f, "distortion_params")
    return DEFAULT_PARAMS if table is None else params_of(table)


def params_of(table: dict[str, list[str]]) -> tuple[str, ...]:
    """The stored parameters of a ``distortion_params`` table (type -> names): their ordered union."""
    return tuple(dict.fromkeys(str(p) for names in table.values() for p in names))


def hdf5_versions() -> dict[str, str]:
    """The versions of the HDF5 stack that writes the files (recorded in every build)."""
    return {"h5py": h5py.__version__, "hdf5": h5py.version.hdf5_version}


def sample_id(task: str, ref_id: int, distortion: str, level: int) -> str:
    return f"{task}-{ref_id:05d}-{distortion}-{level}"


# --- references files ------------------------------------------------------------------------------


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


def open_file(path: Path, kind: str | tuple[str, ...]) -> h5py.File:
    """Open a MyRMB file for reading, checking its kind (one, or any of several) and schema version,
    its storage (``check_storage``) and its attributes (``read_attrs``); errors are one line."""
    path = require_file(path)
    kinds = (kind,) if isinstance(kind, str) else kind
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise MyRMBError(f"{path}: not a readable HDF5 file ({exc})") from None
    found = f.attrs.get("kind")
    if not isinstance(found, str) or found not in kinds:
        f.close()
        wanted = " or ".join(k.split("-")[1] for k in kinds)
        raise MyRMBError(f"{path}: not a MyRMB {wanted} file (kind={found!r})")
    raw = f.attrs.get("schema_version", -1)
    try:
        version = int(raw)
    except (TypeError, ValueError):
        f.close()
        raise MyRMBError(f"{path}: schema_version {raw!r} is not a number") from None
    if version != SCHEMA_VERSION:
        f.close()
        raise MyRMBError(
            f"{path}: schema version {version}, but this toolkit reads schema version {SCHEMA_VERSION}"
        )
    try:
        check_storage(path, f)
        read_attrs(f)
    except BaseException:
        f.close()
        raise
    return f


def check_storage(path: Path, f: h5py.File) -> None:
    """Refuse every way an HDF5 file can make its reader read outside it: soft and external links,
    datasets whose raw storage is an external file, and virtual datasets. MyRMB never writes any of
    them, so each is a foreign or tampered file (an image field pointing at /etc/passwd would be
    exported as pixels)."""
    found: list[str] = []

    def visit(name: str, link) -> None:
        if isinstance(link, h5py.ExternalLink):
            found.append(f"{name} is an external link to {link.filename}:{link.path}")
        elif isinstance(link, h5py.SoftLink):
            found.append(f"{name} is a soft link to {link.path}")
        else:
            obj = f.get(name)
            if isinstance(obj, h5py.Dataset) and obj.is_virtual:
                found.append(f"{name} is a virtual dataset")
            elif isinstance(obj, h5py.Dataset) and obj.external:
                found.append(f"{name} stores its data in external file {obj.external[0][0]!r}")

    f.visititems_links(visit)
    if found:
        raise MyRMBError(f"{path}: refused, {found[0]} (MyRMB files keep all their data inside)")


def dataset_digest(path: Path) -> str:
    """The recorded content digest of a complete dataset file (an incomplete one is refused)."""
    with DatasetFile(path, complete=True) as f:
        return f.digest


# --- reading a dataset file: the one door -------------------------------------------------------------

INDEX_COLUMNS = ("sample_id", "ref_id", "distortion", "level", "split")
# the per-sample score of the frozen policy's decision, by the task's decision metric
_DECISION_FIELD = {"accuracy": "policy_correct", "mae": "policy_mae"}


def _direct_codec(ds: h5py.Dataset) -> str | None:
    """The codec ("none" or "gzip") when each row is one chunk that can be read raw, else None."""
    if ds.chunks != (1, *ds.shape[1:]) or ds.shuffle or ds.fletcher32 or ds.scaleoffset:
        return None
    return {None: "none", "gzip": "gzip"}.get(ds.compression)


def decision_rows(task: str, decision: np.ndarray, label: np.ndarray) -> dict[str, np.ndarray]:
    """The stored fields of the frozen policy's decisions (``policy.decide``) against the labels."""
    if task_spec(task).metric == "accuracy":
        pred = decision.astype(np.int8)
        return {"policy_skill": pred, "policy_correct": pred == label}
    act = decision.astype(np.float32)
    return {"policy_action": act, "policy_mae": np.abs(act - label).mean(1).astype(np.float32)}


class DatasetFile:
    """Every module outside this one reads a dataset (or shard) file through this class.

    It checks kind and schema version on open (``complete=True`` also refuses an unfinished build),
    selects rows by task, split and level, reads columns (byte strings decoded), row blocks and single
    images, and reports the attributes, the distortion parameters and the content digest. With
    ``lazy=True`` nothing is opened until first use, and a pickled copy holds no handle, so a
    DataLoader worker opens its own (robomimic's habit).
    """

    def __init__(
        self, path: str | Path, *, kind: str = KIND_DATASET, complete: bool = False, lazy: bool = False
    ) -> None:
        self.path, self.kind, self.require_complete = Path(path), kind, complete
        self._f: h5py.File | None = None
        self._index: dict[str, pd.DataFrame] = {}
        self._images: dict[tuple[str, str], tuple[h5py.Dataset, str | None]] = {}
        if not lazy:
            self._open()

    def _open(self) -> h5py.File:
        if self._f is None:
            f = open_file(self.path, self.kind)
            try:
                if self.require_complete and not f.attrs.get("complete"):
                    raise MyRMBError(f"{self.path}: incomplete dataset file")
                check_layout(self.path, f)
            except BaseException:
                f.close()
                raise
            self._f = f
        return self._f

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
        self._f, self._images = None, {}

    def __enter__(self) -> DatasetFile:
        self._open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __getstate__(self) -> dict:  # never send an open handle to another process
        return {**self.__dict__, "_f": None, "_index": {}, "_images": {}}

    @contextlib.contextmanager
    def _reading(self, task: str, what: str) -> Iterator[None]:
        """A damaged chunk (HDF5's filter or checksum failing, a bad deflate stream) is one line naming
        the file and the field, not a traceback from deep inside h5py."""
        try:
            yield
        except (OSError, zlib.error) as exc:
            reason = " ".join(str(exc).split())[:160]
            raise MyRMBError(
                f"{self.path}: {task}/{what} cannot be read, the file is damaged ({reason})"
            ) from None
        except UnicodeDecodeError:
            raise MyRMBError(f"{self.path}: {task}/{what} holds bytes that are not ASCII text") from None

    # -- the file as a whole
    @property
    def handle(self) -> h5py.File:
        """The open h5py file (for the digests' checks; readers use the methods below)."""
        return self._open()

    @property
    def attrs(self) -> dict:
        return read_attrs(self._open())

    @property
    def params(self) -> tuple[str, ...]:
        return file_params(self._open())

    @property
    def complete(self) -> bool:
        return bool(self._open().attrs.get("complete"))

    @property
    def digest(self) -> str:
        """The recorded content digest (refused if the build never finished)."""
        f = self._open()
        if not f.attrs.get("complete") or "content_digest" not in f.attrs:
            raise MyRMBError(f"{self.path}: incomplete dataset file")
        return str(f.attrs["content_digest"])

    @property
    def tasks(self) -> tuple[str, ...]:
        f = self._open()
        return tuple(t for t in TASKS if t in f)

    def fields(self, task: str) -> list[str]:
        """The field names (paths inside the task) this file holds for ``task``."""
        return [p for p, _ in fields(task, self.params)]

    def count(self, task: str) -> int:
        return len(self._group(task)["level"])

    def _group(self, task: str) -> h5py.Group:
        f = self._open()
        if task_spec(task).name not in f:
            raise MyRMBError(f"{self.path}: no {task}-level task in this file")
        return f[task]

    def _check(self, task: str, keys) -> None:
        known = set(self.fields(task))
        unknown = [k for k in keys if k not in known]
        if unknown:
            raise MyRMBError(f"{self.path}: task {task!r} has no field(s) {', '.join(unknown)}")

    # -- rows
    def index(self, task: str) -> pd.DataFrame:
        """sample_id, ref_id, distortion, level and split of every row of ``task``, in file order."""
        if task not in self._index:
            import pandas as pd  # imported here: the CLI's start-up (every command) is 0.6 s shorter

            g = self._group(task)
            with self._reading(task, "index"):
                cols = {c: decode(g[c][()]) for c in ROW_COLUMNS}
            if self.complete:  # an unfinished build's unwritten rows are still its fill values
                names = distortion_names(self._open())
                check_rows(self.path, task, cols, names, normalised=self.kind == KIND_DATASET)
            self._index[task] = pd.DataFrame({c: cols[c] for c in INDEX_COLUMNS})
        return self._index[task]

    def rows(self, task: str, split: str | None = None, include_references: bool = True) -> np.ndarray:
        """Row numbers of ``task`` in ``split`` (all splits with None), references kept or not."""
        if split is not None and split not in SPLITS:
            raise MyRMBError(f"unknown split {split!r}; valid splits: {', '.join(SPLITS)}")
        idx = self.index(task)
        mask = np.ones(len(idx), bool) if split is None else np.array(idx["split"] == split, bool)
        if not include_references:
            mask &= idx["level"].to_numpy() > 0
        return np.flatnonzero(mask)

    def reference_rows(self, task: str) -> dict[int, int]:
        """ref_id -> the row of its clean reference."""
        idx = self.index(task)
        refs = idx[idx["level"] == 0]
        return dict(zip(refs["ref_id"].astype(int), refs.index.astype(int)))

    # -- values
    def column(self, task: str, key: str, rows: np.ndarray | None = None) -> np.ndarray:
        """One field of ``task`` (all rows, or the sorted ``rows``); byte strings come back as str."""
        self._check(task, [key])
        ds = self._group(task)[key]
        with self._reading(task, key):
            data = ds[()] if rows is None else self._take(ds, np.asarray(rows, np.int64))
        return decode(data)

    def decision_score(self, task: str) -> np.ndarray:
        """The frozen policy's per-sample decision score in the task's metric (1/0 correct, or MAE)."""
        spec = task_spec(task)
        return self.column(task, _DECISION_FIELD[spec.metric]).astype(np.float64)

    def block(self, task: str, keys, lo: int, hi: int, raw: bool = False) -> dict[str, np.ndarray]:
        """Rows ``lo:hi`` of ``keys`` (decoded unless ``raw``: the stored bytes, for copying)."""
        self._check(task, keys)
        g = self._group(task)
        with self._reading(task, f"rows {lo}-{hi - 1}"):
            return {k: g[k][lo:hi] if raw else decode(g[k][lo:hi]) for k in keys}

    def blocks(self, task: str, keys, rows: np.ndarray, size: int = 256):
        """Blocks of ``keys`` at the sorted ``rows``, each read as one contiguous slice."""
        self._check(task, keys)
        g = self._group(task)
        for a in range(0, len(rows), size):
            sel = np.asarray(rows[a : a + size], np.int64)
            with self._reading(task, f"rows {sel.min()}-{sel.max()}" if len(sel) else "rows"):
                block = {k: decode(self._take(g[k], sel)) for k in keys}
            yield block

    @staticmethod
    def _take(ds: h5py.Dataset, sel: np.ndarray) -> np.ndarray:
        if not len(sel):
            return ds[0:0]
        lo, hi = int(sel.min()), int(sel.max()) + 1
        return ds[lo:hi][sel - lo]

    def sample(self, task: str, keys, row: int) -> dict[str, np.ndarray]:
        """One row of ``keys``: images by a raw chunk read where the layout allows (one row per chunk)."""
        g = self._group(task)
        with self._reading(task, f"row {row}"):
            return {k: self.image(task, k, row) if self.is_image(task, k) else g[k][row] for k in keys}

    def image(self, task: str, key: str, row: int) -> np.ndarray:
        if (task, key) not in self._images:
            ds = self._group(task)[key]
            self._images[task, key] = ds, _direct_codec(ds)
        ds, codec = self._images[task, key]
        with self._reading(task, f"{key} row {row}"):
            return self._image(ds, codec, row)

    @staticmethod
    def _image(ds: h5py.Dataset, codec: str | None, row: int) -> np.ndarray:
        if codec is not None:  # one row per chunk: read the chunk's bytes, skipping h5py's selection path
            try:
                mask, raw = ds.id.read_direct_chunk((row,) + (0,) * (ds.ndim - 1))
            except RuntimeError as exc:  # h5py's word for a chunk that was never written
                raise OSError(f"the chunk of row {row} was never written ({exc})") from None
            if mask == 0:
                data = raw if codec == "none" else zlib.decompress(raw)
                # bytearray: a writable buffer, so torch.from_numpy needs no warning (one 49 KB copy)
                return np.frombuffer(bytearray(data), ds.dtype).reshape(ds.shape[1:])
        return ds[row]

    def is_image(self, task: str, key: str) -> bool:
        return self._group(task)[key].ndim >= 3


def read_references(path: Path) -> ReferenceBatch:
    with open_file(path, KIND_REFERENCES) as f:
        try:
            (task,) = list(f.keys())
            spec = task_spec(task)
            g = f[task]
            arrays = {feat.name: g[feat.name][()] for feat in spec.all_features}
            prov = {k: g[k][()] for k in PROVENANCE if k in g}
        except (KeyError, ValueError) as exc:
            raise MyRMBError(f"{path}: missing or malformed dataset ({exc})") from None
    return ReferenceBatch(task, arrays, prov).check(str(path))


# --- dataset files -----------------------------------------------------------------------------------


def dataset_bytes(counts: dict[str, int], params: tuple[str, ...] = DEFAULT_PARAMS) -> int:
    """The uncompressed size of a dataset file's fields for ``counts`` rows per task (a space check)."""
    return sum(
        n * int(np.prod(field.shape, dtype=np.int64)) * field.dtype.itemsize
        for task, n in counts.items()
        for _, field in fields(task, params)
    )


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
            for path, field in fields(task, self.params):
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
        for path, field in fields(task, self.params):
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
        if normalise:
            with stage("normalise q"):
                self.f.attrs["ed_range"] = json.dumps(normalise_q(self.f))
        with stage("content digest"):
            digest = content_digest(self.f)
        self.f.attrs["content_digest"] = digest
        self.f.attrs["complete"] = True
        self.f.attrs["attrs_digest"] = attrs_digest(self.f)
        return digest


def q_from_ed(ed: np.ndarray) -> tuple[np.ndarray, float, float]:
    """(q, min, max): q = (max - ed) / (max - min) over ``ed`` (float64), as in the paper; all 1 if ED
    is constant."""
    ed = np.asarray(ed, np.float64)
    lo, hi = float(ed.min()), float(ed.max())
    return ((hi - ed) / (hi - lo) if hi > lo else np.ones_like(ed)), lo, hi


def normalise_q(f: h5py.File) -> dict[str, tuple[float, float]]:
    """q from ed over each task's rows (``q_from_ed``), stored as float32; returns (min, max) per task."""
    out = {}
    for task in f:
        q, lo, hi = q_from_ed(f[task]["ed"][()])
        f[task]["q"][()] = q.astype(np.float32)
        f[task].attrs["ed_min"], f[task].attrs["ed_max"] = lo, hi
        out[task] = (lo, hi)
    return out


def iter_datasets(f: h5py.File) -> Iterator[tuple[str, h5py.Dataset]]:
    found: list[tuple[str, h5py.Dataset]] = []
    f.visititems(lambda name, obj: found.append((name, obj)) if isinstance(obj, h5py.Dataset) else None)
    return iter(sorted(found))


def content_digest(f: h5py.File, block_rows: int = 2048, progress=None) -> str:
    """SHA-256 over every dataset's path, dtype, shape and values, in path order.

    It ignores attributes, chunking and compression, so two files with the same content agree whatever
    wrote them (one machine, or merged shards). ``progress`` is told the MiB hashed.
    """
    h = hashlib.sha256()
    for name, ds in iter_datasets(f):
        h.update(f"{name}|{ds.dtype.str}|{ds.shape}\n".encode())
        for a in range(0, ds.shape[0] if ds.shape else 1, block_rows):
            block = np.ascontiguousarray(ds[a : a + block_rows] if ds.shape else ds[()])
            h.update(block.tobytes())
            if progress:
                progress(block.nbytes / MIB)
    return h.hexdigest()


def content_mib(f: h5py.File) -> int:
    """The MiB that ``content_digest`` reads: a progress bar's total."""
    return math.ceil(sum(ds.nbytes for _, ds in iter_datasets(f)) / MIB)


def attrs_digest(f: h5py.File) -> str:
    """SHA-256 over every file attribute but itself: the configuration, versions, policies, digest and
    the complete flag, which ``content_digest`` (datasets only) does not cover."""
    h = hashlib.sha256()
    for k in sorted(f.attrs):
        if k == "attrs_digest":
            continue
        v = f.attrs[k]
        a = np.asarray(v)
        raw = v.encode() if isinstance(v, str) else a.tobytes() + str(a.dtype).encode()
        h.update(f"{k}|{len(raw)}|".encode() + raw)
    return h.hexdigest()


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _object_of(kind: type):
    return lambda v: isinstance(v, dict) and all(isinstance(x, kind) for x in v.values())


# The attributes readers rely on: what each must be once read (JSON ones parsed). Any other attribute is
# returned as stored; one of these of another type is refused when the file is opened, in one line.
ATTRIBUTES: dict[str, tuple[str, object]] = {
    "preset": ("a JSON object", _object_of(object)),
    "policies": ("a JSON object of objects", _object_of(dict)),
    "distortion_params": ("a JSON object of lists", _object_of(list)),
    "distortion_table": ("a JSON object of lists", _object_of(list)),
    "versions": ("a JSON object", _object_of(object)),
    "counts": ("a JSON object of integers", lambda v: isinstance(v, dict) and all(map(_is_int, v.values()))),
    "references": (
        "a JSON object of integers",
        lambda v: isinstance(v, dict) and all(map(_is_int, v.values())),
    ),
    "shard": ("a JSON object", _object_of(object)),
    "kernels": ("a JSON object", _object_of(object)),
    "ed_range": ("a JSON object of lists", _object_of(list)),
    "merged_from": ("a JSON list", lambda v: isinstance(v, list)),
    "seed": ("an integer", _is_int),
    "label_threads": ("an integer", _is_int),
    "precision": ("a string", lambda v: isinstance(v, str)),
    "content_digest": ("a string", lambda v: isinstance(v, str)),
}
MAX_ATTR_BYTES = 4 << 20


def _attr_value(name: str, key: str, v):
    """One stored attribute as a reader sees it: bytes decoded, JSON parsed, numpy scalars unwrapped;
    one of ``ATTRIBUTES`` checked against what it must be."""
    if isinstance(v, bytes):
        try:
            v = v.decode()
        except UnicodeDecodeError:
            raise MyRMBError(f"{name}: attribute {key!r} is not UTF-8 text") from None
    if isinstance(v, str) and len(v) > MAX_ATTR_BYTES:
        raise MyRMBError(f"{name}: attribute {key!r} is larger than {MAX_ATTR_BYTES >> 20} MiB")
    if isinstance(v, str) and v[:1] in "{[":  # JSON objects and lists (a JSON string stays a str)
        try:
            v = json.loads(v)
        except json.JSONDecodeError as exc:
            if key in ATTRIBUTES:
                raise MyRMBError(f"{name}: attribute {key!r} is not valid JSON ({exc.msg})") from None
        except RecursionError:
            raise MyRMBError(f"{name}: attribute {key!r} is JSON nested too deeply") from None
    v = v.item() if isinstance(v, np.generic) else v
    if key in ATTRIBUTES:
        what, ok = ATTRIBUTES[key]
        if not ok(v):
            raise MyRMBError(f"{name}: attribute {key!r} must be {what}, got {type(v).__name__}")
    return v


def attr(f: h5py.File, key: str, default=None):
    """One attribute of ``f`` read and checked like ``read_attrs``; ``default`` where it is absent."""
    return _attr_value(f.filename, key, f.attrs[key]) if key in f.attrs else default


def read_attrs(f: h5py.File) -> dict:
    """Every attribute of ``f``, read and checked (``_attr_value``); a malformed one is one MyRMBError."""
    return {k: _attr_value(f.filename, k, v) for k, v in f.attrs.items()}


def decode(a: np.ndarray) -> np.ndarray:
    """Fixed-length byte strings -> str array."""
    return a.astype(str) if a.dtype.kind == "S" else a


# Errors h5py and numpy raise on a damaged file; validate turns each into one line.
_READ_ERRORS = (
    OSError,
    KeyError,
    ValueError,
    TypeError,
    RuntimeError,
    IndexError,
    AttributeError,
    RecursionError,
)
ATTRS_DIGEST_SINCE = (0, 2)  # files of toolkit 0.2.0 and later carry ``attrs_digest``


def _toolkit(attrs: dict) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in str(attrs.get("toolkit_version", "0")).split(".")[:2])
    except ValueError:
        return (0,)


# Builds this project publishes, by content digest: a digest stored in a file vouches only that the file
# is whole (whoever edits it can recompute it); one of these, a build manifest or ``--expect`` vouches
# that it is the build the user means.
PUBLISHED_DIGESTS = {
    "f89ba0f266513716d70708f85eaafc1d456418ad64bda43af1f1ecbd41d2038f": "the published default build "
    "(myrmb build-dataset, seed 0)",
}


def trusted_digest(path: Path, digest: str, expect: str | None = None) -> str | None:
    """What vouches for a file whose content hashes to ``digest``: ``expect`` (a digest the user
    trusts, whole or its first 16+ hex digits), else the build manifest beside it (``<file>.build.json``),
    else the published builds. Returns what vouched, None where nothing does; a mismatch is refused."""
    if expect is not None:
        want = expect.strip().lower()
        if len(want) < 16 or any(c not in "0123456789abcdef" for c in want):
            raise MyRMBError(
                f"--expect {expect!r}: give the content digest, at least its first 16 hex digits"
            )
        if not digest.startswith(want):
            raise MyRMBError(f"{path}: content digest {digest[:16]}..., not the expected {want[:16]}...")
        return f"the expected digest {want[:16]}..."
    manifest = Path(f"{path}.build.json")
    if manifest.is_file():
        from myrmb_data.fileio import read_json

        recorded = read_json(manifest, "build manifest")
        recorded = recorded.get("content_digest") if isinstance(recorded, dict) else None
        if recorded != digest:
            raise MyRMBError(
                f"{path}: content digest {digest[:16]}..., but its build manifest {manifest.name} records "
                f"{str(recorded)[:16]}...: the file was changed after its build (or the manifest is "
                "another build's)"
            )
        return f"its build manifest {manifest.name}"
    return PUBLISHED_DIGESTS.get(digest)


def validate(path: Path, stage=None, expect: str | None = None) -> dict:
    """Check a dataset (or shard) file against the schema and its recorded digests; raise MyRMBError
    with a one-line reason, else a summary, whose ``trusted`` says what vouches for the content
    (``trusted_digest``; None: nothing beyond the file itself).

    ``stage`` (``progress.StageTimer.stage``) shows the digest, the long part, as a progress bar. A file
    too damaged to read is one line too, never a traceback.
    """
    try:
        summary = _validate(Path(path), stage)
        summary["trusted"] = trusted_digest(Path(path), summary["content_digest"], expect)
        return summary
    except MyRMBError:
        raise
    except _READ_ERRORS as exc:
        msg = " ".join(str(exc).split())[:160]
        raise MyRMBError(f"{path}: damaged or malformed file ({type(exc).__name__}: {msg})") from None


def _validate(path: Path, stage) -> dict:
    with open_file(path, (KIND_DATASET, KIND_SHARD)) as f:
        shard = f.attrs["kind"] == KIND_SHARD  # raw ED, q not yet normalised
        attrs = read_attrs(f)
        complete = f.attrs.get("complete")
        if not isinstance(complete, (bool, np.bool_)) or not complete:
            raise MyRMBError(f"{path}: incomplete file (the build did not finish; complete={complete!r})")
        if not isinstance(attrs.get("content_digest"), str):
            raise MyRMBError(f"{path}: no content digest recorded (a complete file always has one)")
        if "attrs_digest" in f.attrs:
            if f.attrs["attrs_digest"] != attrs_digest(f):
                raise MyRMBError(f"{path}: the attributes do not match their digest (changed or damaged)")
        elif _toolkit(attrs) >= ATTRS_DIGEST_SINCE:
            raise MyRMBError(f"{path}: no attribute digest recorded (toolkit {attrs.get('toolkit_version')})")
        summary: dict = {"tasks": {}}
        missing = [t for t in TASKS if t not in f]
        if missing:
            raise MyRMBError(f"{path}: missing task group {missing[0]!r}")
        check_layout(path, f)
        params = file_params(f)
        for task in TASKS:
            g = f[task]
            for p, field in fields(task, params):
                if g[p].dtype.kind == "f" and not field.nullable:
                    bad = _count_nonfinite(g[p])
                    if bad:
                        raise MyRMBError(f"{path}: {task}/{p} has {bad} NaN or infinite values")
            cols = {c: g[c][()] for c in ROW_COLUMNS}
            check_rows(path, task, cols, distortion_names(f), normalised=not shard)
            summary["tasks"][task] = len(g["level"])
        summary["kind"] = "shard" if shard else "dataset"
        summary["content_digest"] = verify_content(path, f, stage)
    return summary


def verify_content(path: Path, f: h5py.File, stage=None) -> str:
    """The content digest of ``f`` recomputed and compared with the one it records (a flipped bit, an
    edit that did not recompute it); returns it."""
    if stage is None:
        digest = content_digest(f)
    else:
        with stage(f"content digest {Path(path).name} (MiB)", content_mib(f)) as step:
            digest = content_digest(f, progress=step)
    recorded = f.attrs.get("content_digest")
    if recorded != digest:
        raise MyRMBError(
            f"{path}: content digest {digest[:12]} does not match the recorded "
            f"{str(recorded)[:12]} (the file was changed or damaged)"
        )
    return digest


def _count_nonfinite(ds: h5py.Dataset) -> int:
    bad = 0
    for a in range(0, len(ds), 4096):
        bad += int((~np.isfinite(ds[a : a + 4096])).sum())
    return bad


def check_layout(path: Path, f: h5py.File) -> None:
    """Every field of each task group the file holds, at the schema's dtype and shape (metadata only:
    cheap enough for every open, so no reader meets a column it cannot use)."""
    params = file_params(f)
    for task in (t for t in TASKS if t in f):
        g = f[task]
        try:
            n = int(g.attrs["count"])
        except (KeyError, TypeError, ValueError):
            raise MyRMBError(f"{path}: task group {task!r} has no row count") from None
        for p, field in fields(task, params):
            ds = g.get(p)
            if not isinstance(ds, h5py.Dataset):
                raise MyRMBError(f"{path}: missing dataset {task}/{p}")
            if ds.dtype != field.dtype or ds.shape != (n, *field.shape):
                raise MyRMBError(
                    f"{path}: {task}/{p} is {ds.dtype} {ds.shape}, expected {field.dtype} {(n, *field.shape)}"
                )


def distortion_names(f: h5py.File) -> set[str]:
    """The distortion names a file's rows may carry: its recorded types' and the references'."""
    types = attr(f, "distortion_params") or {t: () for t in BUILTIN_TYPES}
    return {DISTORTION_NONE, *map(str, types)}


# The per-row columns whose consistency every reader relies on (``check_rows``).
ROW_COLUMNS = ("sample_id", "ref_id", "distortion", "level", "split", "ed", "q")


def check_rows(path: Path, task: str, cols: dict[str, np.ndarray], names: set[str], normalised: bool) -> None:
    """The facts about a task's rows that selection by split and reference relies on: unique ids,
    known distortions and levels, one reference row per ``ref_id`` and one split per reference, finite
    ED (0 for references) and, once normalised, q in [0, 1]."""
    import pandas as pd  # the CLI's start-up stays fast

    dist, level, ref, split = (decode(cols[c]) for c in ("distortion", "level", "ref_id", "split"))
    ed, q = cols["ed"], cols["q"]
    if len(np.unique(cols["sample_id"])) != len(level):
        raise MyRMBError(f"{path}: {task}/sample_id has duplicates")
    if np.any((level < 0) | (level > 5)):
        raise MyRMBError(f"{path}: {task}/level outside 0..5")
    unknown = sorted(set(np.unique(dist)) - names)
    if unknown:
        raise MyRMBError(
            f"{path}: {task}/distortion has unknown type(s) {', '.join(repr(str(u)) for u in unknown)}"
        )
    if np.any((dist == DISTORTION_NONE) != (level == 0)):
        raise MyRMBError(f"{path}: {task}: level 0 must mark exactly the references")
    if not set(np.unique(split)) <= set(SPLITS):
        raise MyRMBError(f"{path}: {task}/split has values other than {', '.join(SPLITS)}")
    refs = ref[level == 0]
    if len(np.unique(refs)) != len(refs):
        raise MyRMBError(f"{path}: {task}: a reference appears more than once")
    orphans = np.unique(ref[~np.isin(ref, refs)])
    if len(orphans):
        raise MyRMBError(f"{path}: {task}: distorted rows of reference {orphans[0]}, which the file lacks")
    per_ref = pd.DataFrame({"r": ref, "s": split}).groupby("r")["s"].nunique()
    if len(per_ref) and per_ref.max() > 1:
        raise MyRMBError(f"{path}: {task}: reference {per_ref.idxmax()} appears in more than one split")
    if np.any(~np.isfinite(ed)) or np.any(ed < 0) or np.any(ed[level == 0] != 0):
        raise MyRMBError(f"{path}: {task}/ed must be finite, >= 0 and 0 for references")
    if normalised and (np.any(~np.isfinite(q)) or np.any((q < 0) | (q > 1))):
        raise MyRMBError(f"{path}: {task}/q outside [0, 1] or not finite")
