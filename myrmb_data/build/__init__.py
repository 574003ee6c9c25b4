"""``myrmb build-dataset``: source -> distort -> embed -> label -> store.

``config`` holds what a build is given (``BuildConfig``), ``dataset`` builds it here (all of it, or a
range of references), ``execution`` says where it runs (here, or one shard by hand), ``distributed``
runs its shards as Dask tasks and ``shards`` merges them into the file one machine would have written.
The names of ``dataset`` are importable from here; they load (with torch) when first used.
"""

from __future__ import annotations

import importlib

from myrmb_data.build.config import BuildConfig

_FROM_DATASET = (
    "LoadedPolicy",
    "assign_splits",
    "resolve_policy",
    "checkpoint_list",
    "resolve_panel",
    "judge_training",
    "run_policy",
    "label_chunk",
    "versions",
    "shard_range",
    "build_attrs",
    "panel_attrs",
    "build_dataset",
    "reference_ranges",
    "create_dataset",
)
__all__ = ["BuildConfig", *_FROM_DATASET]


def __getattr__(name: str):
    if name in _FROM_DATASET:
        return getattr(importlib.import_module("myrmb_data.build.dataset"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
