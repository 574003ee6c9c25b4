"""One build, here: source -> distort -> embed -> label -> store.

The build is a pure function of (source, preset, seed, reference policies, reference range): every
reference is rendered, distorted and labelled from its own random streams, so a range of references can
be built alone (a shard) and merged.

Where it runs is ``execution`` (here, or one shard by hand), ``distributed`` (shards as Dask tasks)
and ``shards`` (merging shard files into the file one machine would have written).
"""

from __future__ import annotations

import contextlib
import json
import platform
import time
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
import torch

from myrmb_data import __version__
from myrmb_data import distortions as D
from myrmb_data.build.config import BuildConfig
from myrmb_data.core import kernels
from myrmb_data.core.config import record
from myrmb_data.core.devices import device_name, label_kernels, resolve_precision, torch_threads
from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.fileio import atomic_target, check_writable, make_folder, require_file
from myrmb_data.core.progress import StageTimer
from myrmb_data.core.seeding import rng as make_rng
from myrmb_data.core.training import autocast, to_device
from myrmb_data.judges import frozen
from myrmb_data.judges.policy import Policy, decide
from myrmb_data.judges.reference import (
    cache_dir,
    cache_key,
    description_key,
    description_of,
    load_checkpoint,
    save_checkpoint,
    to_torch,
    train_reference_policy,
    training_description,
    training_on,
)
from myrmb_data.sources import get_source
from myrmb_data.sources.base import ReferenceSource
from myrmb_data.store import (
    DISTORTION_NONE,
    JUDGE_PREFIX,
    KIND_DATASET,
    KIND_SHARD,
    SPLITS,
    STRING,
    DatasetWriter,
    dataset_bytes,
    decision_rows,
    hdf5_versions,
    sample_id,
)
from myrmb_data.tasks import TASKS, task_spec
from myrmb_data.tasks.presets import PolicyTraining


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
    judge: int = 0,
) -> LoadedPolicy:
    """Load ``given``, or the shipped judge trained for this configuration (``frozen``), or the cached
    policy of this configuration, or train (and cache) one; ``judge`` j of a panel is trained from seed
    ``cfg.seed + j``."""
    if given is not None:
        policy, info, sha = load_checkpoint(given, task)
        return LoadedPolicy(policy, info, sha, str(given))
    train = judge_training(cfg, task)
    seed = cfg.seed + judge
    shipped = None if cfg.train_judges else frozen.shipped_for(task, source, seed, train, device=cfg.device)
    if shipped is not None:
        path = frozen.locate(shipped)
        policy, info, sha = load_checkpoint(path, task)
        frozen.check(path, shipped, sha)  # the bytes loaded, not only those hashed before
        return LoadedPolicy(policy, info, sha, str(path))
    path = cache_dir() / f"{task}-{cache_key(task, source, seed, train, device=cfg.device)}.pt"
    if path.exists():
        want = training_description(task, source, seed, train, device=cfg.device)
        try:
            return _cached(path, task, want)
        except MyRMBError as exc:  # the cache is the toolkit's own: a damaged or foreign entry is a miss
            log(f"the cached policy cannot be used ({exc}); training it again")
    try:
        make_folder(path.parent)
    except MyRMBError as exc:
        raise MyRMBError(f"{exc} (the policy cache: set $MYRMB_CACHE to a writable folder)") from None
    log(
        f"training the {task}-level reference policy{f' {judge}' if judge else ''} (seed {seed}, "
        f"{train.steps} steps, batch {train.batch}, "
        f"{'bf16' if training_on(train, cfg.device).bf16 else 'fp32'}) on {train.n_train + train.n_val} "
        f"clean samples, rendered first (its progress starts after them); cached at {path}"
    )
    with timer.stage(f"train policy {task}{f' {judge}' if judge else ''}", train.steps) as step:
        policy, info = train_reference_policy(
            task, source, seed, train, workers=workers, device=cfg.device, progress=step
        )
    sha = save_checkpoint(path, policy, info)
    with atomic_target(_sha_file(path), force=True) as tmp:
        tmp.write_text(sha + "\n")
    policy, info, sha = load_checkpoint(path, task)
    return LoadedPolicy(policy, info, sha, str(path))


def _sha_file(path: Path) -> Path:
    """Where the cache records the SHA-256 of the judge it stored under ``path``."""
    return path.with_name(path.name + ".sha256")


def _cached(path: Path, task: str, want: dict) -> LoadedPolicy:
    """The cached judge at ``path``, believed only where its bytes are those the cache stored and its own
    record is of the configuration its name was made from (``want``, a ``training_description``)."""
    policy, info, sha = load_checkpoint(path, task)
    record = _sha_file(path)
    stored = record.read_text().strip() if record.is_file() else None
    if stored != sha:
        why = "no SHA-256 recorded for it" if stored is None else "its SHA-256 is not the one stored"
        raise MyRMBError(f"{path.name}: {why}")
    try:
        got = description_of(info)
    except (KeyError, TypeError):
        got = {}
    if description_key(got) != description_key(want):
        field = next(
            (k for k in want if description_key({k: want[k]}) != description_key({k: got.get(k)})), "?"
        )
        raise MyRMBError(
            f"{path.name}: it records another configuration than its name's ({field} {got.get(field)!r}, "
            f"not {want.get(field)!r})"
        )
    return LoadedPolicy(policy, info, sha, str(path))


def checkpoint_list(given: Path | list[Path] | None) -> list[Path]:
    """A task's given checkpoints as a list: one path, one per judge of a panel, or none."""
    if given is None:
        return []
    return list(given) if isinstance(given, (list, tuple)) else [given]


def resolve_panel(
    task: str,
    cfg: BuildConfig,
    source: ReferenceSource,
    given: Path | list[Path] | None,
    timer: StageTimer,
    workers: int,
    log=print,
) -> list[LoadedPolicy]:
    """The build's ``cfg.panel`` judges of ``task``: the checkpoints ``given`` (one per judge), or
    each judge's cached or newly trained policy (``resolve_policy``)."""
    paths = [require_file(p, "checkpoint") for p in checkpoint_list(given)]
    if paths and len(paths) != cfg.panel:
        raise MyRMBError(
            f"{task}-level judges: {len(paths)} checkpoint(s) given for a panel of {cfg.panel}; "
            "give one per judge, or none to train them"
        )
    if paths:
        return [resolve_policy(task, cfg, source, p, timer, workers, log) for p in paths]
    return [resolve_policy(task, cfg, source, None, timer, workers, log, judge=j) for j in range(cfg.panel)]


def judge_training(cfg: BuildConfig, task: str) -> PolicyTraining:
    """The preset's training of ``task``'s judge at the build's precision (bf16 only when asked for)."""
    train = cfg.preset.policy(task)
    return replace(train, bf16=train.bf16 or cfg.precision == "bf16")


@torch.inference_mode()
def run_policy(
    policy: Policy,
    arrays: dict[str, np.ndarray],
    precision: str,
    threads: int | None = None,
    batch: int = 64,
    device: str = "cpu",
):
    """(head outputs, decision embeddings) of every row, as float32 numpy arrays.

    oneDNN and MKL split their sums across threads, so the last bits of an embedding depend on the
    thread count (measured: ED differed by ~1e-6 between 1 and 2 threads, and between 2 and 3). Labels
    are therefore computed on a fixed ``threads`` (the build's ``label_threads``, recorded in the file):
    the same bytes on any machine of the same kind; more speed comes from more processes (Dask workers).
    On a GPU (``device``) the labels are computed with deterministic, TF32-free kernels
    (``devices.label_kernels``): the same bytes on the same GPU model and software, close to but not
    bit-equal with the CPU's.
    """
    outs, embs = [], []
    n = len(arrays["z"])
    inputs = {k: arrays[k] for k in policy.input_keys}
    dev = torch.device(device)
    policy = policy.to(dev)
    bf16 = resolve_precision(precision, dev) == "bf16"
    with (
        torch_threads(threads) if threads is not None else contextlib.nullcontext(),
        label_kernels(dev),
    ):
        for a in range(0, n, batch):
            b = to_device(to_torch(inputs, slice(a, a + batch)), dev)
            with autocast(dev, bf16):
                out, emb = policy(b)
            outs.append(out.float().cpu().numpy())
            embs.append(emb.float().cpu().numpy())
    return np.concatenate(outs), np.concatenate(embs)


def label_chunk(
    task: str,
    ref_ids: np.ndarray,
    cfg: BuildConfig,
    source: ReferenceSource,
    judges: list[Policy],
    splits: np.ndarray,
) -> dict[str, np.ndarray]:
    """All rows of the references ``ref_ids``: each reference, then its distorted versions, labelled by
    ``judges`` (one, or a panel: then ``judge_ed/<j>`` too, and ``ed`` is judge 0's until the file is
    finished and the panel's replaces it)."""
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
                res = D.distort(refs.arrays[f"images/{v}"], name, level, seed=cfg.seed, keys=keys)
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
    out = _judge_rows(rows, judges, cfg, base[rep], base)
    for p, values in params.items():
        rows[f"params/{p}"] = values
    decision = decide(judges[0].cfg, torch.from_numpy(out)).numpy()
    rows.update(decision_rows(task, decision, rows[spec.label]))
    return rows


def _judge_rows(rows: dict, judges: list[Policy], cfg: BuildConfig, ref_row: np.ndarray, refs: np.ndarray):
    """Each judge's ED of ``rows`` from its reference's (row ``ref_row``; the ``refs`` rows get 0) into
    ``rows`` (``ed``; with a panel ``judge_ed/<j>`` too); returns judge 0's head outputs."""
    for j, policy in enumerate(judges):
        out_j, emb = run_policy(policy, rows, cfg.precision, cfg.label_threads, device=cfg.device)
        ed = np.linalg.norm(emb - emb[ref_row], axis=1).astype(np.float32)
        ed[refs] = 0.0
        if j == 0:
            rows["ed"], out = ed, out_j  # the decisions stored are judge 0's
        if len(judges) > 1:
            rows[f"{JUDGE_PREFIX}{j}"] = ed
    return out


def versions() -> dict[str, str]:
    import simplejpeg

    return {
        "toolkit": __version__,
        "numpy": np.__version__,
        "torch": torch.__version__,
        "opencv": cv2.__version__,
        "simplejpeg": simplejpeg.__version__,
        **hdf5_versions(),
    }


def shard_range(n_refs: int, chunk: int, index: int, count: int) -> range:
    """References of shard ``index`` (1-based) of ``count``: whole chunks, so every chunk (and every
    policy batch inside it) is the same as in a single-machine build and the labels agree bit for bit."""
    if not 1 <= index <= count:
        raise MyRMBError(f"shard {index}/{count}: the index must be 1..{count}")
    n_chunks = -(-n_refs // chunk)
    a, b = (index - 1) * n_chunks // count, index * n_chunks // count
    return range(min(a * chunk, n_refs), min(b * chunk, n_refs))


def build_attrs(cfg: BuildConfig, source: ReferenceSource, panel: dict[str, list[LoadedPolicy]]) -> dict:
    """The file attributes that describe a build's configuration (the same in every shard of it);
    ``panel`` holds each task's judges (judge 0 first)."""
    loaded = {t: judges[0] for t, judges in panel.items()}
    return {
        "config": record(cfg),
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
        "label_device": device_name(cfg.device),
        "kernels": kernels.settings(),
        "policies": {
            t: {
                "sha256": p.sha256,
                "metrics": p.info["metrics"],
                "training": p.info["training"],
                "data": p.info["data"],
                **({"trained_on": p.info["trained_on"]} if "trained_on" in p.info else {}),
            }
            for t, p in loaded.items()
        },
        "counts": {t: cfg.preset.count(t) * cfg.per_reference for t in TASKS},
        "references": {t: cfg.preset.count(t) for t in TASKS},
        **panel_attrs(cfg, panel),
    }


def panel_attrs(cfg: BuildConfig, panel: dict[str, list[LoadedPolicy]]) -> dict:
    """A panel build's attributes (none for one judge, whose files stay as they were): its size and each
    judge's checkpoint and seed."""
    if cfg.panel == 1:
        return {}
    return {
        "judges": cfg.panel,
        "panel": {
            t: [{"sha256": p.sha256, "seed": p.info.get("data", {}).get("seed")} for p in judges]
            for t, judges in panel.items()
        },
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
    cfg = cfg.sized(len(checkpoint_list(v)) for v in policies.values())
    inputs = [p for v in policies.values() for p in checkpoint_list(v)]
    check_writable(out, force, inputs)
    kernels.require_pinned()
    timer = timer or StageTimer()
    source = get_source(cfg.source, cfg.trust_pickle)
    panel = {t: resolve_panel(t, cfg, source, policies.get(t), timer, workers, log) for t in TASKS}
    attrs = build_attrs(cfg, source, panel)
    ranges = reference_ranges(cfg, shard)
    counts = {t: len(r) * cfg.per_reference for t, r in ranges.items()}
    if shard is not None:
        attrs["shard"] = {
            "index": shard[0],
            "count": shard[1],
            "ranges": {t: [r.start, r.stop] for t, r in ranges.items()},
        }
    need = (
        dataset_bytes(counts, D.param_names(cfg.preset.types), cfg.panel) if cfg.compression == "none" else 0
    )
    kind = KIND_DATASET if shard is None else KIND_SHARD
    with (
        atomic_target(out, force, inputs, need) as tmp,
        DatasetWriter(tmp, counts, attrs, cfg.compression, kind=kind) as writer,
    ):
        for task in TASKS:
            judges = [p.policy for p in panel[task]]
            _label_task(writer, task, ranges[task], cfg, source=source, judges=judges, timer=timer)
        digest = writer.finish(normalise=shard is None, timer=timer)
    manifest = {
        "file": str(out),
        "content_digest": digest,
        "counts": counts,
        "stages": dict(timer.times),
        "machine": platform.platform(),
        "threads": torch.get_num_threads(),
        "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    if shard is None:  # <out>.build.json: what vouches for the file (``store.trusted_digest``)
        with atomic_target(out.with_name(out.name + ".build.json"), force=True) as tmp:
            tmp.write_text(json.dumps(manifest, indent=2))
    return manifest


def reference_ranges(cfg: BuildConfig, shard: tuple[int, int] | None) -> dict[str, range]:
    """The references of each task a build labels: all of them, or shard ``(i, N)``'s range."""
    return {
        t: range(cfg.preset.count(t))
        if shard is None
        else shard_range(cfg.preset.count(t), cfg.preset.chunk, *shard)
        for t in TASKS
    }


def _label_task(
    writer: DatasetWriter, task: str, refs: range, cfg: BuildConfig, *, source, judges, timer
) -> None:
    """Label the references ``refs`` of ``task`` chunk by chunk and write their rows."""
    splits = assign_splits(cfg.preset.count(task), cfg.seed, task, cfg.preset.split)
    with timer.stage(f"label {task}", len(refs)) as step:
        for a in range(refs.start, refs.stop, cfg.preset.chunk):
            ids = np.arange(a, min(refs.stop, a + cfg.preset.chunk))
            rows = label_chunk(task, ids, cfg, source, judges, splits)
            writer.write(task, (a - refs.start) * cfg.per_reference, rows)
            step(len(ids))


def create_dataset(
    out: str | Path,
    preset: str = "paper",
    seed: int = 0,
    source: str = "synthetic",
    *,
    force: bool = False,
    workers: int = 1,
    judges: int | None = None,
    log=print,
    progress: bool = True,
) -> dict:
    """Build a MyRMB dataset file, as ``myrmb build-dataset`` does; returns the build summary.

    ``preset`` is ``"paper"`` (56,992 samples) or ``"tiny"`` (520, seconds: 14 s on a 2-core CPU);
    ``source`` is ``"synthetic"`` (the embedded world), ``"luo-raw:PATH"`` or ``"rlds:PATH"``. The same
    seed gives the same bytes. The paper preset's default build (synthetic, seed 0) is labelled by the
    shipped panel (``frozen``) without training; every other configuration trains its judges (or takes
    them from the cache). ``judges`` (default: the preset's, 3 for ``paper``, 1 for ``tiny``) > 1
    labels with a panel of that many per task. ``log`` takes the messages (``print`` by default);
    ``progress=False`` silences the progress bars and lines too.
    """
    from myrmb_data.tasks.presets import get_preset

    cfg = BuildConfig(source, get_preset(preset), seed, judges=judges)
    timer = StageTimer(quiet=not progress)
    return build_dataset(Path(out), cfg, force=force, workers=workers, timer=timer, log=log)
