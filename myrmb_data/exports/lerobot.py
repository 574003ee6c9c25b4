"""``export --format lerobot``: each task as a LeRobot dataset (format v3.0, ``DIR/<task>/``) of whole
demonstrations seen through distorted cameras, the layout ``lerobot.datasets.lerobot_dataset.LeRobotDataset``
reads.

A build stores sampled frames of its source's episodes (its references). The export reads every frame of
each of those episodes again from the build's source and recorded configuration (``Episode``: the
synthetic world renders them from the build's seed and world version; luo-raw and rlds read them from
their files), and writes each one once per reference taken from it, 1 + 5 x 5 times:
clean, and under each distortion type and level, with the build's distortion parameters. The frame the
build sampled is distorted with the build's own random draws, and the export checks that it equals the
stored sample, clean and distorted, byte for byte: a toolkit or world that renders differently is
refused, never exported as the build's. That frame carries the build's labels (``quality.q``,
``quality.ed``, ``quality.labelled`` 1); the judges did not label the others (NaN, 0).

- ``meta/info.json``: codebase version, the source's ``fps`` (the low level: 10 Hz, the control step;
  the high level: one frame per skill decision), frame and episode counts, the splits as episode
  ranges (train, validation, test: the build's split of the reference), the data path and every feature;
- ``meta/tasks.parquet``, ``meta/episodes/chunk-000/file-000.parquet`` (an episode's frame range and data
  file, and ``myrmb/*``: its split, reference, distortion, level and the labelled frame);
- ``meta/stats.json``: min, max, mean, std, count and q01, q10, q50, q90, q99 per feature as LeRobot
  computes them (per episode, then aggregated: quantiles weighted by frame count; images per channel in
  [0, 1]); ``quality.q`` and ``quality.ed`` over their labelled frames only;
- ``data/chunk-000/file-NNN.parquet``: the frames, views as ``Image`` (PNG), written by ``datasets``.

Each frame holds ``observation.images.<view>``, ``observation.state`` (the task's non-image inputs as
floats: z, and the high level's skill history tokens), ``action`` (the expert's: the low level's 4-D
command; the high level's skill one-hot, with its id in ``skill``), the distortion, and
``source.episode`` / ``source.step``.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from myrmb_data import distortions as D
from myrmb_data.core.errors import MyRMBError
from myrmb_data.exports import png_bytes
from myrmb_data.exports.hf import HF_SPLITS, LEVEL_NAMES
from myrmb_data.exports.lerobot_stats import Stats
from myrmb_data.sources import Episode, episodes_of, get_source
from myrmb_data.store import DISTORTION_NONE, SPLITS, DatasetFile
from myrmb_data.tasks import IMAGE_SIZE, TASKS, task_spec
from myrmb_data.tasks.heads import Categorical

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000
FILE_FRAMES = 2000  # frames per data file (an episode is never split between files)
IMAGE_NAMES = ["height", "width", "channels"]
LABELS = ("quality.q", "quality.ed")  # NaN on the frames the judges did not label


@dataclass
class _Variant:
    """One LeRobot episode: a source episode under one distortion and level, and its build row."""

    split: str
    ref_id: int
    distortion: str
    level: int
    row: int
    episode: int  # the source episode and the step of it the build sampled
    step: int


def _state_names(task: str) -> list[str]:
    """``observation.state``: each non-image input of the task, flattened (``history_1`` ...)."""
    names = []
    for ft in task_spec(task).features:
        if ft.name in task_spec(task).input_names:
            n = int(np.prod(ft.shape)) if ft.shape else 1
            names += [ft.name] if n == 1 else [f"{ft.name}_{i + 1}" for i in range(n)]
    return names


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
    names = _state_names(task)
    feats["observation.state"] = {"dtype": "float32", "shape": [len(names)], "names": names}
    if isinstance(spec.head, Categorical):
        classes = list(spec.head.classes)
        feats["action"] = {"dtype": "float32", "shape": [len(classes)], "names": classes}  # one-hot
        feats[spec.label] = {"dtype": "int64", "shape": [1], "names": classes}
    else:
        shape = next(ft.shape for ft in spec.features if ft.name == spec.label)
        feats["action"] = {"dtype": "float32", "shape": list(shape), "names": list(spec.head.names)}
    for k in (*LABELS, "quality.labelled"):
        feats[k] = {"dtype": "float32" if k in LABELS else "int64", "shape": [1], "names": None}
    feats["distortion.type"] = {"dtype": "int64", "shape": [1], "names": [DISTORTION_NONE, *types]}
    feats["distortion.level"] = {"dtype": "int64", "shape": [1], "names": list(LEVEL_NAMES)}
    for k in (
        "source.episode",
        "source.step",
        "timestamp",
        "frame_index",
        "episode_index",
        "index",
        "task_index",
    ):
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


def _variants(f: DatasetFile, task: str, episodes: int | None = None) -> dict[int, list[_Variant]]:
    """The build's rows per reference (clean first, then the file's order), references by split, then
    source episode (each episode is read once however many references it gave), then id; the first
    ``episodes`` references of each split (all with None)."""
    idx = f.index(task)
    idx["row"] = np.arange(len(idx))
    idx["episode"], idx["step"] = f.column(task, "episode"), f.column(task, "step")
    idx["split_order"] = idx["split"].map({s: i for i, s in enumerate(SPLITS)})
    idx = idx.sort_values(["split_order", "episode", "ref_id"], kind="stable")  # the file's order per ref
    if episodes is not None:
        first = idx.groupby("split")["ref_id"].transform(lambda r: r.isin(np.unique(r)[:episodes]))
        idx = idx[first.to_numpy(bool)]
    out: dict[int, list[_Variant]] = {}
    for r in idx.itertuples():
        v = _Variant(
            str(r.split),
            int(r.ref_id),
            str(r.distortion),
            int(r.level),
            int(r.row),
            int(r.episode),
            int(r.step),
        )
        out.setdefault(v.ref_id, []).append(v)
    for variants in out.values():
        variants.sort(key=lambda v: v.level > 0)  # the clean episode first
    return out


def _source(f: DatasetFile, trust_pickle: bool = False):
    """The build's source, as it recorded it; refused when this toolkit's differs from the recorded one."""
    spec = str(f.attrs.get("source_spec") or "")
    source = get_source(spec, trust_pickle)
    if source.describe() != f.attrs.get("source"):
        raise MyRMBError(
            f"{f.path}: built from source {f.attrs.get('source')}, but this toolkit's {spec!r} is "
            f"{source.describe()}: it cannot render the build's episodes"
        )
    return source


def _check_frame(f: DatasetFile, task: str, row: int, images: dict[str, np.ndarray], what: str) -> None:
    stored = f.sample(task, [f"images/{v}" for v in images], row)
    for v, img in images.items():
        if not np.array_equal(stored[f"images/{v}"], img):
            raise MyRMBError(
                f"{f.path}: the {task}-level {what} of row {row} renders differently from the stored sample "
                f"({v} view): this toolkit or its source is not the one that made the build"
            )


def _distorted(f: DatasetFile, task: str, ep: Episode, var: _Variant, seed: int) -> dict[str, np.ndarray]:
    """Every frame's views under the variant's distortion; the sampled frame (``var.step``) with the
    build's draws."""
    spec = task_spec(task)
    out = {}
    for v in spec.views:
        frames = ep.arrays[f"images/{v}"]
        if var.level == 0:
            out[v] = frames
            continue
        keys = [
            (task, var.ref_id, v) if t == var.step else (task, var.ref_id, v, "frame", t)
            for t in range(len(ep))
        ]
        out[v] = D.distort(frames, var.distortion, var.level, seed=seed, keys=keys).images
    if not 0 <= var.step < len(ep):
        raise MyRMBError(f"{f.path}: row {var.row} comes from step {var.step} of a {len(ep)}-frame episode")
    _check_frame(f, task, var.row, {v: out[v][var.step] for v in spec.views}, "frame its build sampled")
    return out


def _frame_values(task: str, ep: Episode, t: int) -> dict:
    """The features of frame ``t`` that do not depend on the distortion."""
    spec = task_spec(task)
    state = [float(x) for name in spec.input_names for x in np.atleast_1d(ep.arrays[name][t])]
    values: dict = {"observation.state": state if len(state) > 1 else state[0]}  # (1,): a scalar column
    label = ep.arrays[spec.label][t]
    if isinstance(spec.head, Categorical):
        values["action"] = np.eye(len(spec.head.classes), dtype=np.float32)[int(label)].tolist()
        values[spec.label] = int(label)
    else:
        values["action"] = label.astype(float).tolist()
    return values


@dataclass
class _Build:
    """What every episode of one task's export reads: the file, its seed and types, the running stats."""

    f: DatasetFile
    task: str
    seed: int
    types: tuple[str, ...]
    stats: Stats


def _episode_frames(b: _Build, ep: Episode, var: _Variant, ids: dict) -> Iterator[dict]:
    """The frames of one LeRobot episode (``ids``: its episode index and its first frame's index)."""
    f, task, stats = b.f, b.task, b.stats
    spec = task_spec(task)
    views = _distorted(f, task, ep, var, b.seed)
    labels = f.sample(task, ["q", "ed"], var.row)
    type_id = {name: i for i, name in enumerate([DISTORTION_NONE, *b.types])}
    columns: dict[str, list] = {}
    for t in range(len(ep)):
        labelled = t == var.step
        values = {
            **_frame_values(task, ep, t),
            "quality.q": float(labels["q"]) if labelled else float("nan"),
            "quality.ed": float(labels["ed"]) if labelled else float("nan"),
            "quality.labelled": int(labelled),
            "distortion.type": type_id[var.distortion],
            "distortion.level": var.level,
            "source.episode": ep.episode,
            "source.step": t,
            "timestamp": t / ep.fps,
            "frame_index": t,
            "episode_index": ids["episode"],
            "index": ids["first"] + t,
            "task_index": 0,
        }
        for k, v in values.items():
            columns.setdefault(k, []).append(v)
        yield {
            f"observation.images.{v}": {"bytes": png_bytes(views[v][t]), "path": None} for v in spec.views
        } | values
    for v in spec.views:
        stats.add_episode(f"observation.images.{v}", views[v], image=True)
    for k, v in columns.items():
        stats.add_episode(k, np.asarray(v, np.float64))


class _DataFiles:
    """Frames into ``data/chunk-000/file-NNN.parquet``, at most ``FILE_FRAMES`` a file, whole episodes."""

    def __init__(self, out: Path, feats: dict) -> None:
        self.out, self.features = out, _hf_features(feats)
        self.frames: list[dict] = []
        self.index = 0

    def add(self, episode: list[dict]) -> int:
        """Queue one episode's frames; returns the file it goes in."""
        if self.frames and len(self.frames) + len(episode) > FILE_FRAMES:
            self.flush()
        self.frames += episode
        return self.index

    def flush(self) -> None:
        import datasets as ds

        if not self.frames:
            return
        path = self.out / "data" / "chunk-000" / f"file-{self.index:03d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        ds.Dataset.from_list(self.frames, features=self.features).to_parquet(str(path))
        self.frames, self.index = [], self.index + 1


def _write_task(f: DatasetFile, task: str, out: Path, progress=None, **options) -> dict:
    episodes = options.get("episodes")
    source, seed = _source(f, options.get("trust_pickle", False)), int(f.attrs["seed"])
    render = episodes_of(source)
    build = _Build(f, task, seed, f.types, Stats())
    feats = _features(task, build.types)
    files, rows = _DataFiles(out, feats), []
    first = 0
    ep = None
    for variants in _variants(f, task, episodes).values():
        if ep is None or ep.episode != variants[0].episode:
            ep = render(task, variants[0].episode, seed)
        for var in variants:
            ids = {"episode": len(rows), "first": first}
            frames = list(_episode_frames(build, ep, var, ids))
            file_index = files.add(frames)
            rows.append(
                _episode_row(task, ids, len(frames), file_index, var, ep) | build.stats.episode_columns()
            )
            first += len(frames)
            if progress:
                progress(1)
    files.flush()
    image_keys = {k for k, ft in feats.items() if ft["dtype"] == "image"}
    _write_meta(f, task, out, rows, feats, build.stats.to_json(image_keys), ep.fps if ep else 1)
    return {name: sum(r["length"] for r in rows if r["myrmb/split"] == name) for name in HF_SPLITS.values()}


def _episode_row(task: str, ids: dict, length: int, file_index: int, var: _Variant, ep: Episode) -> dict:
    return {
        "episode_index": ids["episode"],
        "tasks": [task_spec(task).description],
        "length": length,
        "data/chunk_index": 0,
        "data/file_index": file_index,
        "dataset_from_index": ids["first"],
        "dataset_to_index": ids["first"] + length,
        "meta/episodes/chunk_index": 0,
        "meta/episodes/file_index": 0,
        "myrmb/split": HF_SPLITS[var.split],
        "myrmb/ref_id": var.ref_id,
        "myrmb/distortion": var.distortion,
        "myrmb/level": var.level,
        "myrmb/labelled_frame": var.step,
        "myrmb/timing": ep.timing,
    }


def _write_meta(
    f: DatasetFile, task: str, out: Path, rows: list[dict], feats: dict, stats: dict, fps: int
) -> None:
    """``meta/``: the episodes table, the task, the stats and ``info.json``."""
    description = task_spec(task).description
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
        "total_frames": sum(r["length"] for r in rows),
        "total_tasks": 1,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": splits,
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": None,
        "features": feats,
        "myrmb": {
            "source_content_digest": f.digest,
            "task": task,
            "frames": "every frame of each sampled source episode, rendered again from the build's source",
            "timing": rows[0]["myrmb/timing"] if rows else None,
            **_classes(task_spec(task)),
        },
    }
    (out / "meta" / "info.json").write_text(json.dumps(info, indent=2) + "\n")
    (out / "meta" / "stats.json").write_text(json.dumps(stats, indent=1) + "\n")


def _classes(spec) -> dict:
    """A categorical task's class names (``"skills": [...]`` for the high level), for a reader's labels."""
    return {f"{spec.head.noun}s": list(spec.head.classes)} if isinstance(spec.head, Categorical) else {}


def rows(f: DatasetFile, episodes: int | None = None, trust_pickle: bool = False) -> int:
    """The build's rows the export covers (one LeRobot episode each): its progress bar's total."""
    return sum(sum(map(len, _variants(f, t, episodes).values())) for t in TASKS if t in f.tasks)


def write(f: DatasetFile, out: Path, progress=None, episodes: int | None = None, trust_pickle=False) -> dict:
    """Every task of ``f`` into ``out/<task>``; frames per split of each. The build's source is read
    again (``trust_pickle`` for a source of pickles)."""
    counts = {}
    for task in TASKS:
        if task in f.tasks:
            counts[task] = _write_task(
                f, task, out / task, progress, episodes=episodes, trust_pickle=trust_pickle
            )
    return counts
