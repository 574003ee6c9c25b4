"""Sharded builds: merge N shard files into the dataset a single machine would have written.

A shard (``myrmb build-dataset --shard i/N``) holds the rows of a chunk-aligned reference range of each
task with their raw ED; q is left empty, because it is normalised by the global min and max of ED over
a task. ``merge`` checks that the shards are complete, come from one configuration and cover every shard
index 1..N exactly once, copies their rows into place, then computes q and the content digest over the
whole file, so that the digest equals the single-machine build's.
"""

from __future__ import annotations

import json
from pathlib import Path

from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.fileio import atomic_target, check_writable
from myrmb_data.core.progress import StageTimer
from myrmb_data.store import KIND_SHARD, DatasetFile, DatasetWriter, attrs_digest, verify_content
from myrmb_data.tasks import TASKS

# Attributes every shard of one build must agree on (versions are recorded, not compared: a lab's
# workers may differ in patch versions; the policies' checksums pin what labels the data).
CONFIG_KEYS = (
    "config",
    "source",
    "source_spec",
    "preset",
    "seed",
    "precision",
    "label_threads",
    "compression",
    "distortion_table",
    "distortion_params",
    "jpeg_encoder",
    "policies",
    "counts",
    "references",
)
COPY_ROWS = 1024


def shard_config(attrs: dict) -> dict:
    return {k: attrs.get(k) for k in CONFIG_KEYS}


def read_shard(path: Path, verify: bool = False) -> dict:
    """The attributes of a complete shard file, or one MyRMBError naming it; with ``verify`` its
    content and attributes are checked against the digests it records (what ``merge`` copies)."""
    with DatasetFile(path, kind=KIND_SHARD) as f:
        attrs = f.attrs
        if verify and attrs.get("complete"):
            h5 = f.handle
            if h5.attrs.get("attrs_digest") != attrs_digest(h5):
                raise MyRMBError(f"{path}: the attributes do not match their digest (changed or damaged)")
            verify_content(path, h5)
    if not attrs.get("complete"):
        raise MyRMBError(f"{path}: incomplete shard file (its build did not finish); rebuild this shard")
    if not isinstance(attrs.get("shard"), dict):
        raise MyRMBError(f"{path}: shard file without its shard record")
    return attrs


def check_shards(paths: list[Path]) -> list[tuple[Path, dict]]:
    """The shards ordered by index, after checking configuration, seeds and coverage."""
    if not paths:
        raise MyRMBError("merge needs at least one shard file")
    shards = [(Path(p), read_shard(Path(p), verify=True)) for p in paths]
    first_path, first = shards[0]
    count = first["shard"]["count"]
    seen: dict[int, Path] = {}
    for p, a in shards:
        if a["shard"]["count"] != count:
            raise MyRMBError(
                f"{p}: shard of {a['shard']['count']} shards, but {first_path} is one of {count}"
            )
        mine, theirs = shard_config(a), shard_config(first)
        if mine != theirs:
            diff = [k for k in CONFIG_KEYS if mine[k] != theirs[k]]
            raise MyRMBError(
                f"{p}: a different build configuration than {first_path} ({', '.join(diff)} differ)"
            )
        i = a["shard"]["index"]
        if i in seen:
            raise MyRMBError(f"{p}: shard {i}/{count} given twice (also {seen[i]})")
        seen[i] = p
    missing = [i for i in range(1, count + 1) if i not in seen]
    if missing:
        raise MyRMBError(
            f"shard {missing[0]}/{count} is missing ({len(missing)} of {count} missing; given: "
            + ", ".join(str(seen[i]) for i in sorted(seen))
            + ")"
        )
    ordered = sorted(shards, key=lambda s: s[1]["shard"]["index"])
    for task in TASKS:  # chunk-aligned ranges must tile 0..n without gaps
        pos = 0
        for p, a in ordered:
            start, stop = a["shard"]["ranges"][task]
            if start != pos:
                raise MyRMBError(f"{p}: {task}-level references start at {start}, expected {pos}")
            pos = stop
        if pos != first["references"][task]:
            raise MyRMBError(
                f"shards cover {pos} {task}-level references, the build has {first['references'][task]}"
            )
    return ordered


def merge(paths: list[Path], out: Path, force: bool = False, timer: StageTimer | None = None) -> dict:
    """Write the merged dataset ``out``; returns (content digest, counts)."""
    out = Path(out)
    check_writable(out, force, paths)
    timer = timer or StageTimer()
    ordered = check_shards(paths)
    first = ordered[0][1]
    per = 1 + len(first["preset"]["types"]) * len(first["preset"]["levels"])
    attrs = {
        k: first[k]
        for k in first
        if k
        not in (
            "kind",
            "schema_version",
            "toolkit_version",
            "complete",
            "content_digest",
            "attrs_digest",
            "shard",
        )
    }
    attrs["merged_from"] = [{"index": a["shard"]["index"], "versions": a["versions"]} for _, a in ordered]
    counts = {t: int(first["counts"][t]) for t in TASKS}
    with (
        atomic_target(out, force, paths) as tmp,
        DatasetWriter(tmp, counts, attrs, first["compression"]) as writer,
    ):
        with timer.stage("merge shards", len(ordered)) as step:
            for p, a in ordered:
                with DatasetFile(p, kind=KIND_SHARD) as src:
                    for task in TASKS:
                        base = a["shard"]["ranges"][task][0] * per
                        keys = [k for k in src.fields(task) if k != "q"]
                        n = src.count(task)
                        for lo in range(0, n, COPY_ROWS):
                            rows = src.block(task, keys, lo, min(n, lo + COPY_ROWS), raw=True)
                            writer.write(task, base + lo, rows)
                step(1)
        digest = writer.finish(timer=timer)
    return {"content_digest": digest, "counts": counts, "shards": len(ordered)}


def shard_matches(path: Path, config: dict, index: int, count: int) -> bool:
    """Whether ``path`` already holds the complete shard ``index``/``count`` of this configuration."""
    try:
        a = read_shard(path)
    except MyRMBError:
        return False
    return a["shard"]["index"] == index and a["shard"]["count"] == count and shard_config(a) == config


def config_of(attrs: dict) -> dict:
    return json.loads(json.dumps(shard_config(attrs)))
