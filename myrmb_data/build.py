"""``myrmb build-dataset``: source -> distort -> embed -> label -> store.

The build is a pure function of (source, preset, seed, reference policies, reference range): every
reference is rendered, distorted and labelled from its own random streams, so a range of references can
be built alone (a shard) and merged.
"""

from __future__ import annotations

import contextlib
import json
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import h5py
import numpy as np
import torch

from myrmb_data import __version__
from myrmb_data import distortions as D
from myrmb_data.errors import MyRMBError
from myrmb_data.fileio import atomic_target, check_writable
from myrmb_data.policy import Policy, action_mean
from myrmb_data.presets import Preset
from myrmb_data.progress import StageTimer
from myrmb_data.reference_policy import (
    cache_dir,
    cache_key,
    load_checkpoint,
    save_checkpoint,
    to_torch,
    train_reference_policy,
)
from myrmb_data.seeding import rng as make_rng
from myrmb_data.sources import get_source
from myrmb_data.sources.base import ReferenceSource
from myrmb_data.store import (
    COMPRESSIONS,
    DEFAULT_COMPRESSION,
    DISTORTION_NONE,
    KIND_DATASET,
    KIND_SHARD,
    SPLITS,
    STRING,
    DatasetWriter,
    dataset_bytes,
    finish,
    normalise_q,
    sample_id,
)
from myrmb_data.tasks import TASKS, task_spec

PRECISIONS = ("fp32", "bf16")


@dataclass(frozen=True)
class BuildConfig:
    source: str
    preset: Preset
    seed: int = 0
    precision: str = "fp32"  # of the label embeddings; bf16 only after measuring agreement
    compression: str = DEFAULT_COMPRESSION  # of the images in the file
    label_threads: int = 2  # torch threads of the label embeddings (their last bits depend on it)
    trust_pickle: bool = False  # allow sources whose files are pickles (luo-raw)

    def __post_init__(self) -> None:
        if self.precision not in PRECISIONS:
            raise MyRMBError(f"unknown precision {self.precision!r}; valid: {', '.join(PRECISIONS)}")
        if self.compression not in COMPRESSIONS:
            raise MyRMBError(f"unknown compression {self.compression!r}; valid: {', '.join(COMPRESSIONS)}")
        if self.label_threads < 1:
            raise MyRMBError(f"--label-threads must be >= 1, got {self.label_threads}")

    @property
    def per_reference(self) -> int:
        return 1 + len(self.preset.types) * len(self.preset.levels)


@dataclass
class LoadedPolicy:
    policy: Policy
    info: dict
    sha256: str
    path: str


def assign_splits(n: int, seed: int, task: str, fractions=(0.6, 0.2, 0.2)) -> np.ndarray:
    """Split of each of ``n`` references: a seeded permutation cut 60/20/20 (by default)."""
    order = make_rng(seed, "split", task).permutation(n)
    n_train = int(round(fractions[0] * n))
    n_val = int(round(fractions[1] * n))
    split = np.empty(n, dtype=object)
    split[order[:n_train]] = SPLITS[0]
    split[order[n_train : n_train + n_val]] = SPLITS[1]
    split[order[n_train + n_val :]] = SPLITS[2]
    return split.astype(str)


def resolve_policy(
    task: str,
    cfg: BuildConfig,
    source: ReferenceSource,
    given: Path | None,
    timer: StageTimer,
    workers: int,
    log=print,
) -> LoadedPolicy:
    """Load ``given``, or the cached policy of this configuration, or train (and cache) one."""
    if given is not None:
        policy, info, sha = load_checkpoint(given, task)
        return LoadedPolicy(policy, info, sha, str(given))
    train = cfg.preset.policy(task)
    path = cache_dir() / f"{task}-{cache_key(task, source, cfg.seed, train)}.pt"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        log(
            f"training the {task}-level reference policy ({train.steps} steps, batch {train.batch}); "
            f"cached at {path}"
        )
        with timer.stage(f"train policy {task}", train.steps) as step:
            policy, info = train_reference_policy(
                task, source, cfg.seed, train, workers=workers, progress=step
            )
        save_checkpoint(path, policy, info)
    policy, info, sha = load_checkpoint(path, task)
    return LoadedPolicy(policy, info, sha, str(path))


@contextlib.contextmanager
def torch_threads(n: int):
    """Run the enclosed torch work on exactly ``n`` intra-op threads."""
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


@torch.inference_mode()
def run_policy(
    policy: Policy, arrays: dict[str, np.ndarray], precision: str, threads: int | None = None, batch: int = 64
):
    """(head outputs, decision embeddings) of every row, as float32 numpy arrays.

    oneDNN and MKL split their sums across threads, so the last bits of an embedding depend on the
    thread count (measured: ED differed by ~1e-6 between 1 and 2 threads, and between 2 and 3). Labels
    are therefore computed on a fixed ``threads`` (the build's ``label_threads``, recorded in the file):
    the same bytes on any machine of the same kind; more speed comes from more processes (Dask workers).
    """
    outs, embs = [], []
    n = len(arrays["z"])
    inputs = {k: arrays[k] for k in policy.input_keys}
    with torch_threads(threads) if threads is not None else contextlib.nullcontext():
        for a in range(0, n, batch):
            b = to_torch(inputs, slice(a, a + batch))
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16"):
                out, emb = policy(b)
            outs.append(out.float().numpy())
            embs.append(emb.float().numpy())
    return np.concatenate(outs), np.concatenate(embs)


def label_chunk(
    task: str,
    ref_ids: np.ndarray,
    cfg: BuildConfig,
    source: ReferenceSource,
    policy: Policy,
    splits: np.ndarray,
) -> dict[str, np.ndarray]:
    """All rows of the references ``ref_ids``: each reference, then its distorted versions."""
    spec = task_spec(task)
    refs = source.references(task, ref_ids, cfg.seed)
    per = cfg.per_reference
    n = len(ref_ids) * per
    rows: dict[str, np.ndarray] = {}
    rep = np.repeat(np.arange(len(ref_ids)), per)  # the reference of each row
    for key, value in {**refs.arrays, **refs.provenance}.items():
        if not key.startswith("images/"):
            rows[key] = value[rep]
    images = {v: np.empty((n, *refs.arrays[f"images/{v}"].shape[1:]), np.uint8) for v in spec.views}
    rows["ref_id"] = np.asarray(ref_ids, np.int32)[rep]
    rows["distortion"] = np.empty(n, dtype=f"S{STRING['distortion']}")
    rows["level"] = np.zeros(n, np.int8)
    rows["sample_id"] = np.empty(n, dtype=f"S{STRING['sample_id']}")
    rows["split"] = splits[np.asarray(ref_ids)][rep].astype(f"S{STRING['split']}")
    params = {p: np.full(n, np.nan, np.float32) for p in D.param_names(cfg.preset.types)}
    base = np.arange(len(ref_ids)) * per
    for v in spec.views:
        images[v][base] = refs.arrays[f"images/{v}"]
    rows["distortion"][base] = DISTORTION_NONE.encode()
    j = 1
    for name in cfg.preset.types:
        for level in cfg.preset.levels:
            idx = base + j
            for v in spec.views:
                keys = [(task, int(r), v) for r in ref_ids]
                res = D.distort(refs.arrays[f"images/{v}"], name, level, cfg.seed, keys)
                images[v][idx] = res.images
                for p, values in res.params.items():
                    # every view of a sample draws its own angle; the stored one is the first view's
                    if v == spec.views[0]:
                        params[p][idx] = values
            rows["distortion"][idx] = name.encode()
            rows["level"][idx] = level
            j += 1
    for i in range(n):
        rows["sample_id"][i] = sample_id(
            task, int(rows["ref_id"][i]), rows["distortion"][i].decode(), int(rows["level"][i])
        ).encode()
    for v in spec.views:
        rows[f"images/{v}"] = images[v]
    out, emb = run_policy(policy, rows, cfg.precision, cfg.label_threads)
    ed = np.linalg.norm(emb - emb[base[rep]], axis=1).astype(np.float32)
    ed[base] = 0.0
    rows["ed"] = ed
    for p, values in params.items():
        rows[f"params/{p}"] = values
    if task == "high":
        pred = out.argmax(1).astype(np.int8)
        rows["policy_skill"] = pred
        rows["policy_correct"] = pred == rows["skill"]
    else:
        act = action_mean(torch.from_numpy(out)).numpy().astype(np.float32)
        rows["policy_action"] = act
        rows["policy_mae"] = np.abs(act - rows["action"]).mean(1).astype(np.float32)
    return rows


def versions() -> dict[str, str]:
    import simplejpeg

    return {
        "toolkit": __version__,
        "numpy": np.__version__,
        "torch": torch.__version__,
        "opencv": cv2.__version__,
        "simplejpeg": simplejpeg.__version__,
        "h5py": h5py.__version__,
        "hdf5": h5py.version.hdf5_version,
    }


def shard_range(n_refs: int, chunk: int, index: int, count: int) -> range:
    """References of shard ``index`` (1-based) of ``count``: whole chunks, so every chunk (and every
    policy batch inside it) is the same as in a single-machine build and the labels agree bit for bit."""
    if not 1 <= index <= count:
        raise MyRMBError(f"shard {index}/{count}: the index must be 1..{count}")
    n_chunks = -(-n_refs // chunk)
    a, b = (index - 1) * n_chunks // count, index * n_chunks // count
    return range(min(a * chunk, n_refs), min(b * chunk, n_refs))


def build_attrs(cfg: BuildConfig, source: ReferenceSource, loaded: dict[str, LoadedPolicy]) -> dict:
    """The file attributes that describe a build's configuration (the same in every shard of it)."""
    return {
        "source": source.describe(),
        "source_spec": cfg.source,
        "preset": cfg.preset.to_dict(),
        "seed": cfg.seed,
        "precision": cfg.precision,
        "label_threads": cfg.label_threads,
        "compression": cfg.compression,
        "distortion_table": {n: [dict(lv) for lv in D.get_distortion(n).levels] for n in cfg.preset.types},
        "distortion_params": {n: list(D.get_distortion(n).param_names) for n in cfg.preset.types},
        "jpeg_encoder": D.jpeg_encoder(),
        "versions": versions(),
        "policies": {
            t: {
                "sha256": p.sha256,
                "metrics": p.info["metrics"],
                "training": p.info["training"],
                "data": p.info["data"],
            }
            for t, p in loaded.items()
        },
        "counts": {t: cfg.preset.count(t) * cfg.per_reference for t in TASKS},
        "references": {t: cfg.preset.count(t) for t in TASKS},
    }


def build_dataset(
    out: Path,
    cfg: BuildConfig,
    policies: dict[str, Path | None] | None = None,
    force: bool = False,
    workers: int = 1,
    timer: StageTimer | None = None,
    log=print,
    shard: tuple[int, int] | None = None,
) -> dict:
    """Build the dataset file ``out``; returns a summary (counts, digest, stage timings).

    With ``shard=(i, N)`` only the i-th of N reference ranges of each task is built, into a shard file
    (kind ``myrmb-shard``) holding raw ED and no q yet; ``shards.merge`` joins the N shards.
    """
    out = Path(out)
    policies = policies or {}
    check_writable(out, force, policies.values())
    timer = timer or StageTimer()
    source = get_source(cfg.source, cfg.trust_pickle)
    loaded = {t: resolve_policy(t, cfg, source, policies.get(t), timer, workers, log) for t in TASKS}
    attrs = build_attrs(cfg, source, loaded)
    ranges = {
        t: range(cfg.preset.count(t))
        if shard is None
        else shard_range(cfg.preset.count(t), cfg.preset.chunk, *shard)
        for t in TASKS
    }
    counts = {t: len(r) * cfg.per_reference for t, r in ranges.items()}
    if shard is not None:
        attrs["shard"] = {
            "index": shard[0],
            "count": shard[1],
            "ranges": {t: [r.start, r.stop] for t, r in ranges.items()},
        }
    need = dataset_bytes(counts, D.param_names(cfg.preset.types)) if cfg.compression == "none" else 0
    with (
        atomic_target(out, force, policies.values(), need) as tmp,
        h5py.File(tmp, "w", track_order=True) as f,
    ):
        writer = DatasetWriter(
            f, counts, attrs, cfg.compression, KIND_DATASET if shard is None else KIND_SHARD
        )
        for task in TASKS:
            n_refs, r = cfg.preset.count(task), ranges[task]
            splits = assign_splits(n_refs, cfg.seed, task, cfg.preset.split)
            with timer.stage(f"label {task}", len(r)) as step:
                for a in range(r.start, r.stop, cfg.preset.chunk):
                    ids = np.arange(a, min(r.stop, a + cfg.preset.chunk))
                    rows = label_chunk(task, ids, cfg, source, loaded[task].policy, splits)
                    writer.write(task, (a - r.start) * cfg.per_reference, rows)
                    step(len(ids))
        if shard is None:
            with timer.stage("normalise q"):
                f.attrs["ed_range"] = json.dumps(normalise_q(f))
        digest = finish(f, timer)
    manifest = {
        "file": str(out),
        "content_digest": digest,
        "counts": counts,
        "stages": dict(timer.times),
        "machine": platform.platform(),
        "threads": torch.get_num_threads(),
        "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    if shard is None:
        with atomic_target(out.with_name(out.name + ".build.json"), force=True) as tmp:
            tmp.write_text(json.dumps(manifest, indent=2))
    return manifest


def create_dataset(
    out: str | Path,
    preset: str = "paper",
    seed: int = 0,
    source: str = "synthetic",
    *,
    force: bool = False,
    workers: int = 1,
    log=print,
) -> dict:
    """Build a MyRMB dataset file, as ``myrmb build-dataset`` does; returns the build summary.

    ``preset`` is ``"paper"`` (56,992 samples) or ``"tiny"`` (520, about a minute on a laptop);
    ``source`` is ``"synthetic"`` (the embedded world), ``"luo-raw:PATH"`` or ``"rlds:PATH"``. The same
    seed gives the same bytes. The frozen reference policies are trained (or taken from the cache).
    """
    from myrmb_data.presets import get_preset

    cfg = BuildConfig(source, get_preset(preset), seed)
    return build_dataset(Path(out), cfg, force=force, workers=workers, log=log)
