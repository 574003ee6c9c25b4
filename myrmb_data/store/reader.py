"""Reading MyRMB files: ``DatasetFile``, the one door every other module reads a dataset or shard
through (rows by task, split and level; columns; row blocks; images), and references files."""

from __future__ import annotations

import contextlib
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import h5py
import numpy as np

from myrmb_data.core.errors import MyRMBError
from myrmb_data.sources.base import PROVENANCE, ReferenceBatch
from myrmb_data.store.integrity import (
    attr,
    check_layout,
    check_rows,
    decode,
    distortion_names,
    file_judges,
    file_params,
    open_file,
    read_attrs,
)
from myrmb_data.store.schema import (
    INDEX_COLUMNS,
    KIND_DATASET,
    KIND_REFERENCES,
    LEGACY_TYPES,
    ROW_COLUMNS,
    SPLITS,
    fields,
)
from myrmb_data.tasks import TASKS, task_spec

if TYPE_CHECKING:
    import pandas as pd


def dataset_digest(path: Path) -> str:
    """The recorded content digest of a complete dataset file (an incomplete one is refused)."""
    with DatasetFile(path, complete=True) as f:
        return f.digest


def _direct_codec(ds: h5py.Dataset) -> str | None:
    """The codec ("none" or "gzip") when each row is one chunk that can be read raw, else None."""
    if ds.chunks != (1, *ds.shape[1:]) or ds.shuffle or ds.fletcher32 or ds.scaleoffset:
        return None
    return {None: "none", "gzip": "gzip"}.get(ds.compression)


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
        self._finite_keys: dict[str, set[str]] = {}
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
    def judges(self) -> int:
        """The size of the panel that labelled the file (1: one judge, ``ed`` its own)."""
        return file_judges(self._open())

    @property
    def types(self) -> tuple[str, ...]:
        """The distortion types the build used, in its order (``LEGACY_TYPES`` for older files)."""
        return tuple(attr(self._open(), "distortion_params") or LEGACY_TYPES)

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
        return [p for p, _ in fields(task, self.params, self.judges)]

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
        return self._finite(task, key, decode(data))

    def _finite(self, task: str, key: str, data: np.ndarray) -> np.ndarray:
        """``data`` of ``key``, refused where a float field the schema keeps finite holds NaN or inf (a
        derived label no reader should pass on)."""
        if data.dtype.kind == "f" and key in self._finite_fields(task) and not np.isfinite(data).all():
            raise MyRMBError(f"{self.path}: {task}/{key} has NaN or infinite values")
        return data

    def _finite_fields(self, task: str) -> set[str]:
        if self.kind == KIND_REFERENCES:
            return set()
        if task not in self._finite_keys:
            params, judges = self.params, self.judges
            self._finite_keys[task] = {
                p for p, fd in fields(task, params, judges) if fd.dtype.kind == "f" and not fd.nullable
            }
        return self._finite_keys[task]

    def decision_score(self, task: str) -> np.ndarray:
        """The frozen policy's per-sample decision score in the task's metric (1/0 correct, or MAE)."""
        return self.column(task, task_spec(task).head.score_field).astype(np.float64)

    def block(self, task: str, keys, lo: int, hi: int, raw: bool = False) -> dict[str, np.ndarray]:
        """Rows ``lo:hi`` of ``keys`` (decoded unless ``raw``: the stored bytes, for copying)."""
        self._check(task, keys)
        g = self._group(task)
        with self._reading(task, f"rows {lo}-{hi - 1}"):
            out = {k: g[k][lo:hi] if raw else decode(g[k][lo:hi]) for k in keys}
        return out if raw else {k: self._finite(task, k, v) for k, v in out.items()}

    def blocks(self, task: str, keys, rows: np.ndarray, size: int = 256):
        """Blocks of ``keys`` at the sorted ``rows``, each read as one contiguous slice."""
        self._check(task, keys)
        g = self._group(task)
        for a in range(0, len(rows), size):
            sel = np.asarray(rows[a : a + size], np.int64)
            with self._reading(task, f"rows {sel.min()}-{sel.max()}" if len(sel) else "rows"):
                block = {k: decode(self._take(g[k], sel)) for k in keys}
            yield {k: self._finite(task, k, v) for k, v in block.items()}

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
