"""``MyRMBDataset``: a PyTorch Dataset over one task and split of a MyRMB file.

Like robomimic's HDF5 dataset, it opens the file lazily, once per worker process, on the first
``__getitem__``, and holds no open handle when a DataLoader forks its workers.

Keys are named as in every export (``images.side``, ``params.jpeg_quality``: the file's path with dots,
``key_name``); the file's own spelling (``images/side``) is accepted in ``keys`` and, with a
DeprecationWarning, when reading a sample. Integer fields come as int64 (class targets for
``F.cross_entropy``), floats as float32.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from myrmb_data.core.errors import MyRMBError
from myrmb_data.store import SPLITS, DatasetFile
from myrmb_data.tasks import task_spec

LAYOUTS = ("hwc-uint8", "chw-float")
REFERENCE_PREFIX = "reference."  # pair_reference: the clean reference's views, reference.images.<view>


def key_name(path: str) -> str:
    """The key of a file field in samples and exports: ``images/side`` -> ``images.side``."""
    return path.replace("/", ".")


class Sample(dict):
    """One sample's fields by key; a file path (``images/side``) still finds its key, with a warning."""

    def __missing__(self, key):
        if isinstance(key, str) and "/" in key and key_name(key) in self:
            warnings.warn(
                f"sample[{key!r}] is deprecated; the key is {key_name(key)!r}",
                DeprecationWarning,
                stacklevel=2,
            )
            return self[key_name(key)]
        raise KeyError(key)


class MyRMBDataset(Dataset):
    """Samples of ``task`` in ``split`` (or all rows with ``split=None``) as dicts of tensors.

    ``keys`` picks the fields (default: the views, z, the task's label, ed and q); strings (sample_id,
    distortion, split) come back as Python strings. Views come as stored, ``layout="hwc-uint8"``
    (H, W, 3) uint8, or as ``"chw-float"`` (3, H, W) float32 in [0, 1], torchvision's convention;
    ``transform``, if given, is applied to each view after the layout (e.g. ``MyRMBDistortion``, a
    ``torchvision.transforms.v2`` pipeline). ``pair_reference`` adds each distorted sample's clean
    reference views as ``reference.images.<view>`` (untransformed), for full-reference IQA.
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
        pair_reference: bool = False,
    ) -> None:
        if layout not in LAYOUTS:
            raise MyRMBError(f"unknown layout {layout!r}; valid: {', '.join(LAYOUTS)}")
        self.transform, self.layout = transform, layout
        self.path = Path(path)
        self.task = task_spec(task).name
        if split is not None and split not in SPLITS:
            raise MyRMBError(f"unknown split {split!r}; valid splits: {', '.join(SPLITS)}")
        with DatasetFile(self.path) as f:
            available = set(f.fields(self.task))
            keys = None if keys is None else tuple(k.replace(".", "/") for k in keys)
            if keys is None:
                keys = tuple(f"images/{v}" for v in task_spec(task).views) + tuple(
                    k for k in self.DEFAULT_KEYS if k in available
                )
            unknown = [k for k in keys if k not in available]
            if unknown:
                raise MyRMBError(f"{self.path}: task {task!r} has no field(s) {', '.join(unknown)}")
            self.keys = keys
            self.rows = f.rows(self.task, split, include_references)
            self._images = {k for k in keys if f.is_image(self.task, k)}
            self._ref_rows = None
            if pair_reference:
                by_ref = f.reference_rows(self.task)
                ref_ids = f.column(self.task, "ref_id", self.rows)
                self._ref_rows = np.array([by_ref[int(r)] for r in ref_ids], np.int64)
        self._file = DatasetFile(self.path, lazy=True)  # opened in the process that first reads
        self._columns: dict[str, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> dict:
        if not self._columns:  # small per-row fields are read whole, once per process
            self._columns = {
                k: self._file.column(self.task, k, self.rows) for k in self.keys if k not in self._images
            }
        row = int(self.rows[i])
        out = Sample()
        for k in self.keys:
            if k in self._images:
                out[key_name(k)] = self._view(k, row, self.transform)
                if self._ref_rows is not None:
                    out[REFERENCE_PREFIX + key_name(k)] = self._view(k, int(self._ref_rows[i]), None)
            else:
                v = self._columns[k][i]
                if isinstance(v, str):
                    out[key_name(k)] = str(v)
                    continue
                v = np.asarray(v)
                out[key_name(k)] = torch.from_numpy(v.astype(np.int64) if v.dtype.kind in "iu" else v)
        return out

    def _view(self, key: str, row: int, transform) -> torch.Tensor:
        img = torch.from_numpy(self._file.image(self.task, key, row))
        if self.layout == "chw-float":
            img = img.permute(2, 0, 1).float().div_(255)
        return transform(img) if transform is not None else img

    def __getstate__(self) -> dict:  # a worker reads its own columns through its own handle
        return {**self.__dict__, "_columns": {}}

    def close(self) -> None:
        self._file.close()
        self._columns = {}
