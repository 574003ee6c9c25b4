"""What a MyRMB file holds: its kinds, its fields (``FIELDS``, the one table the writer, ``validate``,
the PyTorch Dataset and DATASET_CARD.md read), their stored names and widths, and the sizes they take.
The distortion name width and level range are the distortion registry's (``distortions.NAME_BYTES``,
``MAX_LEVEL``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from myrmb_data.distortions import MAX_LEVEL, NAME_BYTES
from myrmb_data.tasks import TASKS, task_spec

SCHEMA_VERSION = 1
KIND_REFERENCES = "myrmb-references"
KIND_DATASET = "myrmb-dataset"
KIND_SHARD = "myrmb-shard"  # a dataset file of one reference range, raw ed, q not yet normalised
DISTORTION_NONE = "none"
MIB = 1 << 20
SPLITS = ("train", "val", "test")
# What a file written before files recorded their types (``distortion_params``) holds: these types and
# these parameters, fixed for good (whatever the registry or the presets become)
LEGACY_TYPES = ("agn", "gb", "mb", "jpeg", "md")
DEFAULT_PARAMS = ("noise_sigma", "blur_sigma", "motion_length", "motion_angle", "jpeg_quality")
# Image compression (benchmarks/store.py, 128x128 views, one per chunk): none reads ~57k img/s at 1.0 of raw
# size; lzf ~8k img/s at 0.60 but its output is not byte-stable between runs (liblzf leaves its hash table
# uninitialised); gzip-1 ~4.5k img/s at 0.48, byte-stable. The default keeps files byte-identical and
# reads fastest; `--compression gzip` halves the file.
COMPRESSIONS = {
    "none": {},
    "gzip": {"compression": "gzip", "compression_opts": 1},
    "lzf": {"compression": "lzf"},
}


DEFAULT_COMPRESSION = "none"
STRING = {"sample_id": 32, "distortion": NAME_BYTES, "split": 8}


@dataclass(frozen=True)
class Field:
    path: str  # inside the task group
    dtype: np.dtype
    shape: tuple[int, ...]  # per row
    description: str
    tasks: tuple[str, ...] = ()  # the tasks that have it (``_f``: every registered task)
    nullable: bool = False  # NaN allowed (parameters a distortion did not use; q in an un-merged shard)
    # computed by the judges (the labels and the judge's decisions): the part of a build whose last bits
    # may differ between CPU kinds; everything else is the build's *data*, identical on every machine
    judged: bool = False


def _f(path, dtype, shape, description, tasks=None, nullable=False, judged=False) -> Field:
    return Field(
        path, np.dtype(dtype), shape, description, tuple(TASKS) if tasks is None else tasks, nullable, judged
    )


def _build_fields() -> tuple[Field, ...]:
    """Every field of the registered tasks but the distortion parameters and the panel's, in the order a
    file stores them: the tasks' features, the rows' provenance and label, then each task's decisions."""
    out: list[Field] = []
    for name, spec in TASKS.items():
        for feat in spec.all_features:
            out.append(Field(feat.name, feat.dtype, feat.shape, feat.description, (name,)))
    merged: dict[str, Field] = {}
    for f in out:  # features common to both tasks (z, shared views) become one field
        if f.path in merged:
            merged[f.path] = Field(f.path, f.dtype, f.shape, f.description, merged[f.path].tasks + f.tasks)
        else:
            merged[f.path] = f
    rest = [
        _f("sample_id", f"S{STRING['sample_id']}", (), "unique, stable id: task-ref-type-level"),
        _f("ref_id", np.int32, (), "reference index within the task"),
        _f("distortion", f"S{STRING['distortion']}", (), "the distortion type's name; none for references"),
        _f("level", np.int8, (), f"distortion level 1..{MAX_LEVEL}; 0 for references"),
        _f(
            "ed",
            np.float32,
            (),
            "Euclidean distance between the frozen policy's embeddings of the "
            "reference and this sample; 0 for references",
            judged=True,
        ),
        _f(
            "q",
            np.float32,
            (),
            "normalised quality (max - ed) / (max - min) over the task",
            nullable=True,
            judged=True,
        ),
        _f("split", f"S{STRING['split']}", (), "train, val or test, by reference"),
        _f("episode", np.int32, (), "source episode the reference came from"),
        _f("step", np.int32, (), "step within that episode"),
    ]
    decisions = [  # flat in the table as <task>_policy_...; stored as <task>/policy_...
        _f(f"{task}_{d.name}", d.dtype, d.shape, d.description, (task,), judged=True)
        for task, spec in TASKS.items()
        for d in spec.head.decision_fields
    ]
    return tuple(merged.values()) + tuple(rest) + tuple(decisions)


MAX_JUDGES = 16
JUDGE_PREFIX = "judge_ed/"


def judge_fields(judges: int) -> tuple[Field, ...]:
    """``judge_ed/<j>``, each panel judge's own ED, in a build labelled by a panel (``judges`` > 1);
    ``ed`` is then the panel's (``panel_ed``). A one-judge build has no such fields."""
    if judges <= 1:
        return ()
    return tuple(
        _f(
            f"{JUDGE_PREFIX}{j}",
            np.float32,
            (),
            f"ED of panel judge {j} (trained from seed + {j})",
            judged=True,
        )
        for j in range(judges)
    )


def panel_ed(eds: np.ndarray, distorted: np.ndarray) -> np.ndarray:
    """The panel's label from its judges' ED (``eds``: rows x judges): each judge's ED divided by its
    standard deviation over the ``distorted`` rows, averaged, on the judges' mean scale (float64).

    As a MOS averages raters: no judge weighs more for embedding at a larger scale. References stay 0;
    centring each judge too would shift the average by a constant, which q's min-max removes."""
    eds = np.asarray(eds, np.float64)
    sd = eds[distorted].std(axis=0)
    sd = np.where(sd > 0, sd, 1.0)
    return (eds / sd).mean(axis=1) * sd.mean()


def param_fields(params: tuple[str, ...]) -> tuple[Field, ...]:
    """``params/<name>`` for each distortion parameter a build records."""
    return tuple(
        _f(f"params/{p}", np.float32, (), f"distortion parameter {p}; NaN if unused", nullable=True)
        for p in params
    )


FIELDS: tuple[Field, ...] = _build_fields() + param_fields(DEFAULT_PARAMS)  # the built-in tasks and types


def stored_path(field: Field, task: str) -> str:
    """Where ``field`` lies inside ``task``'s group (a decision field loses its task prefix)."""
    prefix = f"{task}_policy_"
    return field.path[len(task) + 1 :] if field.path.startswith(prefix) else field.path


def fields(task: str, params: tuple[str, ...] = DEFAULT_PARAMS, judges: int = 1) -> list[tuple[str, Field]]:
    """(path inside the task group, field) for every field of ``task``; ``params`` are the distortion
    parameters of the build (``file_params`` of a file, ``distortions.param_names(types)`` of a preset),
    ``judges`` the size of its judge panel (``file_judges``)."""
    task_spec(task)
    extra = param_fields(tuple(params)) + judge_fields(judges)
    return [(stored_path(f, task), f) for f in _build_fields() + extra if task in f.tasks]


def params_of(table: dict[str, list[str]]) -> tuple[str, ...]:
    """The stored parameters of a ``distortion_params`` table (type -> names): their ordered union."""
    return tuple(dict.fromkeys(str(p) for names in table.values() for p in names))


def sample_id(task: str, ref_id: int, distortion: str, level: int) -> str:
    return f"{task}-{ref_id:05d}-{distortion}-{level}"


INDEX_COLUMNS = ("sample_id", "ref_id", "distortion", "level", "split")


def decision_rows(task: str, decision: np.ndarray, label: np.ndarray) -> dict[str, np.ndarray]:
    """The stored fields of the frozen policy's decisions (``policy.decide``) against the labels."""
    return task_spec(task).head.decision_rows(decision, label)


def dataset_bytes(counts: dict[str, int], params: tuple[str, ...] = DEFAULT_PARAMS, judges: int = 1) -> int:
    """The uncompressed size of a dataset file's fields for ``counts`` rows per task (a space check)."""
    return sum(
        n * int(np.prod(field.shape, dtype=np.int64)) * field.dtype.itemsize
        for task, n in counts.items()
        for _, field in fields(task, params, judges)
    )


def q_from_ed(ed: np.ndarray) -> tuple[np.ndarray, float, float]:
    """(q, min, max): q = (max - ed) / (max - min) over ``ed`` (float64), as in the paper; all 1 if ED
    is constant."""
    ed = np.asarray(ed, np.float64)
    lo, hi = float(ed.min()), float(ed.max())
    return ((hi - ed) / (hi - lo) if hi > lo else np.ones_like(ed)), lo, hi


# The per-row columns whose consistency every reader relies on (``check_rows``).
ROW_COLUMNS = ("sample_id", "ref_id", "distortion", "level", "split", "ed", "q")
