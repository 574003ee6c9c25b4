"""``MyRMBDataset``: a PyTorch Dataset over one task and split of a MyRMB file.

Like robomimic's HDF5 dataset, it opens the file lazily, once per worker process, on the first
``__getitem__``, and holds no open handle when a DataLoader forks its workers.
"""

from __future__ import annotations

import zlib
from pathlib import Path

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from myrmb_data.errors import MyRMBError
from myrmb_data.store import KIND_DATASET, SPLITS, decode, fields, file_params, open_file
from myrmb_data.tasks import task_spec


def _direct_codec(ds: h5py.Dataset) -> str | None:
    """The codec ("none" or "gzip") when each row is one chunk that can be read raw, else None."""
    if ds.chunks != (1, *ds.shape[1:]) or ds.shuffle or ds.fletcher32 or ds.scaleoffset:
        return None
    return {None: "none", "gzip": "gzip"}.get(ds.compression)


LAYOUTS = ("hwc-uint8", "chw-float")


class MyRMBDataset(Dataset):
    """Samples of ``task`` in ``split`` (or all rows with ``split=None``) as dicts of tensors.

    ``keys`` picks the fields (default: the views, z, the task's label, ed and q); strings (sample_id,
    distortion, split) come back as Python strings. Views come as stored, ``layout="hwc-uint8"``
    (H, W, 3) uint8, or as ``"chw-float"`` (3, H, W) float32 in [0, 1], torchvision's convention;
    ``transform``, if given, is applied to each view after the layout (e.g. ``MyRMBDistortion``, a
    ``torchvision.transforms.v2`` pipeline).
    """

    DEFAULT_KEYS = (
        "z",
        "history",
        "skill",
        "action",
        "ed",
        "q",
        "level",
        "ref_id",
        "sample_id",
        "distortion",
    )

    def __init__(
        self,
        path: str | Path,
        task: str,
        split: str | None = "train",
        keys: tuple[str, ...] | None = None,
        include_references: bool = True,
        transform=None,
        layout: str = "hwc-uint8",
    ) -> None:
        if layout not in LAYOUTS:
            raise MyRMBError(f"unknown layout {layout!r}; valid: {', '.join(LAYOUTS)}")
        self.transform, self.layout = transform, layout
        self.path = Path(path)
        self.task = task_spec(task).name
        if split is not None and split not in SPLITS:
            raise MyRMBError(f"unknown split {split!r}; valid splits: {', '.join(SPLITS)}")
        with open_file(self.path, KIND_DATASET) as f:
            available = {p for p, _ in fields(self.task, file_params(f))}
        if keys is None:
            keys = tuple(f"images/{v}" for v in task_spec(task).views) + tuple(
                k for k in self.DEFAULT_KEYS if k in available
            )
        unknown = [k for k in keys if k not in available]
        if unknown:
            raise MyRMBError(f"{self.path}: task {task!r} has no field(s) {', '.join(unknown)}")
        self.keys = keys
        with open_file(self.path, KIND_DATASET) as f:
            g = f[self.task]
            mask = np.ones(len(g["level"]), bool)
            if split is not None:
                mask &= decode(g["split"][()]) == split
            if not include_references:
                mask &= g["level"][()] > 0
        self.rows = np.flatnonzero(mask)
        self._file: h5py.File | None = None
        self._columns: dict[str, np.ndarray] = {}
        self._arrays: dict[str, h5py.Dataset] = {}
        self._direct: dict[str, str | None] = {}

    def __len__(self) -> int:
        return len(self.rows)

    def _open(self) -> None:
        """Open the file in this process; small per-row fields are read whole, images stay on disk."""
        self._file = h5py.File(self.path, "r")
        g = self._file[self.task]
        for k in self.keys:
            ds = g[k]
            if ds.ndim >= 3:
                self._arrays[k] = ds
                self._direct[k] = _direct_codec(ds)
            else:
                col = ds[()][self.rows]
                self._columns[k] = decode(col) if col.dtype.kind == "S" else col

    def __getitem__(self, i: int) -> dict:
        if self._file is None:
            self._open()
        row = int(self.rows[i])
        out: dict = {}
        for k in self.keys:
            if k in self._arrays:
                img = torch.from_numpy(self._read_image(k, row))
                if self.layout == "chw-float":
                    img = img.permute(2, 0, 1).float().div_(255)
                out[k] = self.transform(img) if self.transform is not None else img
            else:
                v = self._columns[k][i]
                out[k] = str(v) if isinstance(v, str) else torch.from_numpy(np.asarray(v))
        return out

    def _read_image(self, key: str, row: int) -> np.ndarray:
        ds, codec = self._arrays[key], self._direct[key]
        if codec is not None:  # one row per chunk: read the chunk's bytes, skipping h5py's selection path
            mask, raw = ds.id.read_direct_chunk((row,) + (0,) * (ds.ndim - 1))
            if mask == 0:
                data = raw if codec == "none" else zlib.decompress(raw)
                # bytearray: a writable buffer, so torch.from_numpy needs no warning (one 49 KB copy)
                return np.frombuffer(bytearray(data), ds.dtype).reshape(ds.shape[1:])
        return ds[row]

    def __getstate__(self) -> dict:  # never send an open handle to a worker
        state = self.__dict__.copy()
        state.update(_file=None, _columns={}, _arrays={}, _direct={})
        return state

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
        self._file, self._columns, self._arrays, self._direct = None, {}, {}, {}
