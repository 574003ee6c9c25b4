"""``export --format lerobot``: each task as a LeRobot dataset (format v3.0, ``DIR/<task>/``), the layout
``lerobot.datasets.lerobot_dataset.LeRobotDataset`` reads:

- ``meta/info.json``: codebase version, fps, frame and episode counts, the splits as episode ranges, the
  data path pattern and every feature (dtype, shape, names);
- ``meta/tasks.parquet`` (task string -> ``task_index``), ``meta/episodes/chunk-000/file-000.parquet``
  (one row per episode: its frames' range and data file), ``meta/stats.json`` (min, max, mean, std, count);
- ``data/chunk-000/file-NNN.parquet``: the frames, views as ``Image`` (PNG), written by ``datasets``.

An episode is one source episode's references under one distortion type and level (or clean), in step
order; episodes are grouped by split (``train``, ``validation``, ``test``). Each frame holds
``observation.images.<view>``, ``observation.state`` (z), the high level's ``observation.skill_history``,
``action`` (the expert's: the skill at the high level, the 4-D action at the low level), and the build's
labels as ``quality.q``, ``quality.ed``, ``distortion.type`` and ``distortion.level`` (``names`` in
``info.json``). Frames are the references a build sampled, not every step: ``timestamp`` is the frame's
index over ``FPS``, ``source.step`` the step it came from.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from myrmb_data.exports import png_bytes
from myrmb_data.exports.hf import HF_SPLITS, LEVEL_NAMES
from myrmb_data.heads import Categorical
from myrmb_data.store import DISTORTION_NONE, SPLITS, DatasetFile
from myrmb_data.tasks import HISTORY_LEN, IMAGE_SIZE, TASKS, task_spec

CODEBASE_VERSION = "v3.0"
FPS = 10
CHUNKS_SIZE = 1000
FILE_FRAMES = 2000  # frames per data file (an episode is never split between files)
IMAGE_NAMES = ["height", "width", "channels"]


def _features(task: str, types: tuple[str, ...]) -> dict:
    spec = task_spec(task)
    feats = {
        f"observation.images.{v}": {
            "dtype": "image",
            "shape": [IMAGE_SIZE, IMAGE_SIZE, 3],
            "names": IMAGE_NAMES,
        }
        for v in spec.views
    }
    feats["observation.state"] = {"dtype": "float32", "shape": [1], "names": ["z"]}
    if "history" in spec.input_names:
        feats["observation.skill_history"] = {"dtype": "int64", "shape": [HISTORY_LEN], "names": None}
    label = next(ft for ft in spec.features if ft.name == spec.label)  # the expert's decision: the action
    if label.shape:
        feats["action"] = {"dtype": "float32", "shape": list(label.shape), "names": list(spec.head.names)}
    else:
        feats["action"] = {"dtype": "int64", "shape": [1], "names": [spec.label]}
    feats["quality.q"] = {"dtype": "float32", "shape": [1], "names": None}
    feats["quality.ed"] = {"dtype": "float32", "shape": [1], "names": None}
    feats["distortion.type"] = {"dtype": "int64", "shape": [1], "names": [DISTORTION_NONE, *types]}
    feats["distortion.level"] = {"dtype": "int64", "shape": [1], "names": list(LEVEL_NAMES)}
    feats["source.step"] = {"dtype": "int64", "shape": [1], "names": None}
    for k in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        feats[k] = {"dtype": "float32" if k == "timestamp" else "int64", "shape": [1], "names": None}
    return feats


def _hf_features(feats: dict):
    """The ``datasets.Features`` LeRobot reads a data file with (``get_hf_features_from_features``)."""
    import datasets as ds

    out = {}
    for k, ft in feats.items():
        if ft["dtype"] == "image":
            out[k] = ds.Image()
        elif ft["shape"] == [1]:
            out[k] = ds.Value(ft["dtype"])
        else:
            out[k] = ds.Sequence(ds.Value(ft["dtype"]), length=ft["shape"][0])
    return ds.Features(out)


def _episodes(f: DatasetFile, task: str) -> list[tuple[str, np.ndarray]]:
    """(split, file rows in step order) of every episode, grouped by split."""
    idx = f.index(task)
    idx["episode"] = f.column(task, "episode")
    idx["step"] = f.column(task, "step")
    idx["row"] = np.arange(len(idx))
    order = {s: i for i, s in enumerate(SPLITS)}
    idx["split_order"] = idx["split"].map(order)
    idx = idx.sort_values(["split_order", "episode", "distortion", "level", "step", "row"], kind="stable")
    groups = idx.groupby(["split_order", "episode", "distortion", "level"], sort=False)
    return [(SPLITS[int(key[0])], g["row"].to_numpy()) for key, g in groups]


class _Stats:
    """Running min, max, mean and std per feature (per channel for images, in [0, 1]), as LeRobot's."""

    def __init__(self) -> None:
        self.acc: dict[str, list] = {}

    def add(self, key: str, value: np.ndarray, image: bool = False) -> None:
        x = (
            value.reshape(-1, 3).astype(np.float64) / 255
            if image
            else np.atleast_1d(value).astype(np.float64)[None]
        )
        a = self.acc.setdefault(
            key, [x.min(0), x.max(0), np.zeros(x.shape[1]), np.zeros(x.shape[1]), 0, image]
        )
        a[0], a[1] = np.minimum(a[0], x.min(0)), np.maximum(a[1], x.max(0))
        a[2] += x.sum(0)
        a[3] += (x * x).sum(0)
        a[4] += len(x)

    def to_json(self, frames: int) -> dict:
        out = {}
        for k, (lo, hi, s, s2, n, image) in self.acc.items():
            mean = s / n
            std = np.sqrt(np.maximum(s2 / n - mean * mean, 0))
            shape = (3, 1, 1) if image else (-1,)
            out[k] = {
                "min": lo.reshape(shape).tolist(),
                "max": hi.reshape(shape).tolist(),
                "mean": mean.reshape(shape).tolist(),
                "std": std.reshape(shape).tolist(),
                "count": [frames],
            }
        return out


def _text(value) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def _frames(f: DatasetFile, task: str, episodes, first: int, stats: _Stats, types, task_index: int):
    spec = task_spec(task)
    type_id = {name: i for i, name in enumerate([DISTORTION_NONE, *types])}
    keys = [f"images/{v}" for v in spec.views] + ["z", spec.label, "q", "ed", "distortion", "level", "step"]
    history = "history" in spec.input_names
    if history:
        keys.append("history")
    index = first
    for ep, (_, rows) in episodes:
        for frame, row in enumerate(rows):
            s = f.sample(task, keys, int(row))
            out = {
                f"observation.images.{v}": {"bytes": png_bytes(s[f"images/{v}"]), "path": None}
                for v in spec.views
            }
            for v in spec.views:
                stats.add(f"observation.images.{v}", s[f"images/{v}"], image=True)
            values = {
                "observation.state": float(s["z"]),  # a shape-(1,) feature is a scalar column
                "action": s[spec.label].astype(float).tolist() if s[spec.label].shape else int(s[spec.label]),
                "quality.q": float(s["q"]),
                "quality.ed": float(s["ed"]),
                "distortion.type": type_id[_text(s["distortion"])],
                "distortion.level": int(s["level"]),
                "source.step": int(s["step"]),
                "timestamp": frame / FPS,
                "frame_index": frame,
                "episode_index": ep,
                "index": index,
                "task_index": task_index,
            }
            if history:
                values["observation.skill_history"] = s["history"].astype(int).tolist()
            for k, v in values.items():
                stats.add(k, np.asarray(v, np.float64))
            out.update(values)
            index += 1
            yield out


def _write_task(f: DatasetFile, task: str, out: Path, progress=None) -> dict:
    import datasets as ds

    types = f.types
    feats = _features(task, types)
    episodes = list(enumerate(_episodes(f, task)))
    description = task_spec(task).description
    stats = _Stats()
    files: list[list] = [[]]  # episodes per data file, whole episodes only
    size = 0
    for ep in episodes:
        if files[-1] and size + len(ep[1][1]) > FILE_FRAMES:
            files.append([])
            size = 0
        files[-1].append(ep)
        size += len(ep[1][1])
    rows, first = [], 0
    for file_index, eps in enumerate(files):
        if not eps:
            continue
        frames = list(_frames(f, task, eps, first, stats, types, 0))  # at most FILE_FRAMES rows
        data = ds.Dataset.from_list(frames, features=_hf_features(feats))
        path = out / "data" / "chunk-000" / f"file-{file_index:03d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        data.to_parquet(str(path))
        for ep, (split, r) in eps:
            rows.append(
                {
                    "episode_index": ep,
                    "tasks": [description],
                    "length": len(r),
                    "data/chunk_index": 0,
                    "data/file_index": file_index,
                    "dataset_from_index": first,
                    "dataset_to_index": first + len(r),
                    "meta/episodes/chunk_index": 0,
                    "meta/episodes/file_index": 0,
                    "myrmb/split": HF_SPLITS[split],
                }
            )
            first += len(r)
        if progress:
            progress(sum(len(r) for _, (_, r) in eps))
    _write_meta(f, task, out, rows, feats, stats)
    return {name: sum(r["length"] for r in rows if r["myrmb/split"] == name) for name in HF_SPLITS.values()}


def _write_meta(f: DatasetFile, task: str, out: Path, rows: list[dict], feats: dict, stats: _Stats) -> None:
    """``meta/``: the episodes table, the task, the stats and ``info.json``."""
    description = task_spec(task).description
    first = sum(r["length"] for r in rows)
    (out / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    pd.DataFrame(rows).to_parquet(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    pd.DataFrame({"task_index": [0]}, index=pd.Index([description], name="task")).to_parquet(
        out / "meta" / "tasks.parquet"
    )
    splits = {}
    for name in HF_SPLITS.values():
        eps = [r["episode_index"] for r in rows if r["myrmb/split"] == name]
        if eps:
            splits[name] = f"{min(eps)}:{max(eps) + 1}"
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": "myrmb-cable-routing",
        "total_episodes": len(rows),
        "total_frames": first,
        "total_tasks": 1,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": FPS,
        "splits": splits,
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": None,
        "features": feats,
        "myrmb": {"source_content_digest": f.digest, "task": task, **_classes(task_spec(task))},
    }
    (out / "meta" / "info.json").write_text(json.dumps(info, indent=2) + "\n")
    (out / "meta" / "stats.json").write_text(json.dumps(stats.to_json(first), indent=1) + "\n")


def _classes(spec) -> dict:
    """A categorical task's class names (``"skills": [...]`` for the high level), for a reader's labels."""
    return {f"{spec.head.noun}s": list(spec.head.classes)} if isinstance(spec.head, Categorical) else {}


def write(f: DatasetFile, out: Path, progress=None) -> dict:
    counts = {}
    for task in TASKS:
        if task in f.tasks:
            counts[task] = _write_task(f, task, out / task, progress)
    return counts
