"""Whether a MyRMB file is what it says. Opening refuses a file of another kind or schema and one that
reads outside itself (links, external or virtual storage); attributes are read by their type table;
the content and attribute digests, the digests a user can trust (published, the build manifest,
``--expect``) and ``validate``'s checks of layout and rows."""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import h5py
import numpy as np

from myrmb_data.core.errors import MyRMBError, setting
from myrmb_data.core.fileio import require_file
from myrmb_data.distortions import MAX_LEVEL
from myrmb_data.store.schema import (
    DEFAULT_PARAMS,
    DISTORTION_NONE,
    JUDGE_PREFIX,
    KIND_DATASET,
    KIND_SHARD,
    LEGACY_TYPES,
    MAX_JUDGES,
    MIB,
    ROW_COLUMNS,
    SCHEMA_VERSION,
    SPLITS,
    fields,
    panel_ed,
    params_of,
    q_from_ed,
    sample_id,
)
from myrmb_data.tasks import TASKS, task_spec

if TYPE_CHECKING:
    pass


def file_params(f: h5py.File) -> tuple[str, ...]:
    """The distortion parameters a file records: from its ``distortion_params`` attribute (type ->
    names), or the built-ins' for files written before it existed."""
    table = attr(f, "distortion_params")
    return DEFAULT_PARAMS if table is None else params_of(table)


def file_judges(f: h5py.File) -> int:
    """The size of the judge panel that labelled a file (1 where it records none)."""
    return int(attr(f, "judges") or 1)


def hdf5_versions() -> dict[str, str]:
    """The versions of the HDF5 stack that writes the files (recorded in every build)."""
    return {"h5py": h5py.__version__, "hdf5": h5py.version.hdf5_version}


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


def iter_datasets(f: h5py.File) -> Iterator[tuple[str, h5py.Dataset]]:
    found: list[tuple[str, h5py.Dataset]] = []
    f.visititems(lambda name, obj: found.append((name, obj)) if isinstance(obj, h5py.Dataset) else None)
    return iter(sorted(found))


def content_digest(f: h5py.File, block_rows: int = 2048, progress=None, per_field: dict | None = None) -> str:
    """SHA-256 over every dataset's path, dtype, shape and values, in path order.

    It ignores attributes, chunking and compression, so two files with the same content agree whatever
    wrote them (one machine, or merged shards). ``progress`` is told the MiB hashed; ``per_field``, where
    given, receives each dataset's own SHA-256 over the same bytes (``published.field_digests``).
    """
    h = hashlib.sha256()
    for name, ds in iter_datasets(f):
        head = f"{name}|{ds.dtype.str}|{ds.shape}\n".encode()
        h.update(head)
        one = hashlib.sha256(head) if per_field is not None else None
        for a in range(0, ds.shape[0] if ds.shape else 1, block_rows):
            block = np.ascontiguousarray(ds[a : a + block_rows] if ds.shape else ds[()])
            h.update(block)  # its bytes, as tobytes() gives them, without a copy
            if one is not None:
                one.update(block)
            if progress:
                progress(block.nbytes / MIB)
        if one is not None:
            per_field[name] = one.hexdigest()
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
    "config": ("a JSON object", _object_of(object)),
    "kernels": ("a JSON object", _object_of(object)),
    "ed_range": ("a JSON object of lists", _object_of(list)),
    "merged_from": ("a JSON list", lambda v: isinstance(v, list)),
    "seed": ("an integer", _is_int),
    "label_threads": ("an integer", _is_int),
    "judges": (f"an integer 1..{MAX_JUDGES}", lambda v: _is_int(v) and 1 <= v <= MAX_JUDGES),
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


# Builds this project published, by content digest: a digest stored in a file vouches only that the file
# is whole (whoever edits it can recompute it); one of these, a build manifest or ``--expect`` vouches
# that it is the build the user means. The builds published with their labels (``store.published``,
# today's default among them) vouch for themselves there.
PUBLISHED_DIGESTS = {
    "f89ba0f266513716d70708f85eaafc1d456418ad64bda43af1f1ecbd41d2038f": "the default build of toolkit 0.2 "
    "(seed 0, one judge per task: judge 0 of today's shipped panel)",
}


def expected_digest(expect: str) -> str:
    """``--expect`` as a digest prefix: lower-case hex, at least 16 digits."""
    want = expect.strip().lower()
    if len(want) < 16 or any(c not in "0123456789abcdef" for c in want):
        raise MyRMBError(
            f"{setting('expect', repr(expect))}: give the content digest, at least its first 16 hex digits"
        )
    return want


def trusted_digest(path: Path, digest: str, expect: str | None = None) -> str | None:
    """What vouches for a file whose content hashes to ``digest``: ``expect`` (a digest the user
    trusts, whole or its first 16+ hex digits), else the build manifest beside it (``<file>.build.json``),
    else the published builds. Returns what vouched, None where nothing does; a mismatch is refused."""
    if expect is not None:
        want = expected_digest(expect)
        if not digest.startswith(want):
            raise MyRMBError(f"{path}: content digest {digest[:16]}..., not the expected {want[:16]}...")
        return f"the expected digest {want[:16]}..."
    manifest = Path(f"{path}.build.json")
    if manifest.is_file():
        from myrmb_data.core.fileio import read_json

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
        params, judges = file_params(f), file_judges(f)
        for task in TASKS:
            g = f[task]
            for p, field in fields(task, params, judges):
                if g[p].dtype.kind == "f" and not field.nullable:
                    bad = _count_nonfinite(g[p])
                    if bad:
                        raise MyRMBError(f"{path}: {task}/{p} has {bad} NaN or infinite values")
            cols = {c: g[c][()] for c in ROW_COLUMNS}
            check_rows(path, task, cols, distortion_names(f), normalised=not shard)
            summary["tasks"][task] = len(g["level"])
        summary["kind"] = "shard" if shard else "dataset"
        summary["content_digest"] = verify_content(path, f, stage)
        for task in TASKS:  # after the digest: an edit that did not recompute it is named as one
            check_derived(path, f[task], task, judges, normalised=not shard)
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
    params, judges = file_params(f), file_judges(f)
    for task in (t for t in TASKS if t in f):
        g = f[task]
        try:
            n = int(g.attrs["count"])
        except (KeyError, TypeError, ValueError):
            raise MyRMBError(f"{path}: task group {task!r} has no row count") from None
        for p, field in fields(task, params, judges):
            ds = g.get(p)
            if not isinstance(ds, h5py.Dataset):
                raise MyRMBError(f"{path}: missing dataset {task}/{p}")
            if ds.dtype != field.dtype or ds.shape != (n, *field.shape):
                raise MyRMBError(
                    f"{path}: {task}/{p} is {ds.dtype} {ds.shape}, expected {field.dtype} {(n, *field.shape)}"
                )


def distortion_names(f: h5py.File) -> set[str]:
    """The distortion names a file's rows may carry: its recorded types' and the references'."""
    types = attr(f, "distortion_params") or {t: () for t in LEGACY_TYPES}
    return {DISTORTION_NONE, *map(str, types)}


# How far a derived float field may be from its recomputation, as a share of its largest value: the
# recomputation runs numpy's float64 sums, whose SIMD order may differ between CPUs in the last bits.
DERIVED_TOLERANCE = 1e-6


def check_derived(path: Path, g: h5py.Group, task: str, judges: int, normalised: bool) -> None:
    """Every derived field of a task against what it is derived from: a panel's ``ed`` from its judges'
    (``panel_ed``; judge 0's in a shard, which keeps raw ED), ``q`` from ``ed`` (``q_from_ed``), and the
    stored decision fields from the decision (``Head.decision_rows``)."""
    level = g["level"][()]
    ed = g["ed"][()]
    if judges > 1:
        eds = np.stack([g[f"{JUDGE_PREFIX}{j}"][()] for j in range(judges)], axis=1)  # finite: checked
        want = panel_ed(eds, level > 0) if normalised else eds[:, 0]
        _close(path, f"{task}/ed", ed, want, "the panel's label from its judges' ED")
    if normalised:
        _close(path, f"{task}/q", g["q"][()], q_from_ed(ed)[0], "(max - ed) / (max - min) of its ed")
    head = task_spec(task).head
    choice, score = (d.name for d in head.decision_fields)
    want = head.decision_rows(g[choice][()], g[task_spec(task).label][()])
    if want[score].dtype.kind == "f":
        _close(path, f"{task}/{score}", g[score][()], want[score], "the decision's score against the label")
    elif not np.array_equal(g[score][()], want[score]):
        raise MyRMBError(f"{path}: {task}/{score} does not follow from {task}/{choice} and the label")


def _close(path: Path, name: str, got: np.ndarray, want: np.ndarray, what: str) -> None:
    scale = float(np.max(np.abs(want), initial=0.0)) or 1.0
    dev = float(np.max(np.abs(got.astype(np.float64) - want), initial=0.0)) / scale
    if not dev <= DERIVED_TOLERANCE:
        raise MyRMBError(f"{path}: {name} is not {what} (off by {dev:.3g} of its largest value)")


def check_rows(path: Path, task: str, cols: dict[str, np.ndarray], names: set[str], normalised: bool) -> None:
    """The facts about a task's rows that selection by split and reference relies on: unique ids,
    known distortions and levels, one reference row per ``ref_id`` and one split per reference, finite
    ED (0 for references) and, once normalised, q in [0, 1]."""
    import pandas as pd  # the CLI's start-up stays fast

    dist, level, ref, split = (decode(cols[c]) for c in ("distortion", "level", "ref_id", "split"))
    ed, q = cols["ed"], cols["q"]
    if len(np.unique(cols["sample_id"])) != len(level):
        raise MyRMBError(f"{path}: {task}/sample_id has duplicates")
    if np.any((level < 0) | (level > MAX_LEVEL)):
        raise MyRMBError(f"{path}: {task}/level outside 0..{MAX_LEVEL}")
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
    ids = decode(cols["sample_id"])
    for i, (sid, r, d, lv) in enumerate(zip(ids, ref, dist, level)):
        if sid != sample_id(task, int(r), str(d), int(lv)):  # derived: every reader may rely on its form
            raise MyRMBError(f"{path}: {task}/sample_id of row {i} is {str(sid)!r}, not the id its row makes")
