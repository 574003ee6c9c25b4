"""``myrmb eval-iqa``: score an IQA method (or a file of predictions) against MyRMB's quality labels.

1. Scores: a full-reference method compares each view with the same view of its reference; a
   no-reference method scores each view; a sample's score is the mean (or, with ``view_pool="min"``, the
   worst) over its views, on the method's own scale.
2. Normalisation as the paper's (``criteria.normalise``): scores already on the labels' [0, 1] scale
   (SSIM, CLIP-IQA+, the learned q-hat) as they are; every other method min-max over the evaluated
   samples, flipped for lower-is-better methods (``--normalise minmax`` rescales every method).
   References are left out by default; with ``include_references`` a reference scores against
   itself, and an infinite PSNR (identical images) is set to the largest finite PSNR evaluated, so that
   references tie with the best distorted sample instead of stretching the scale.
3. Criteria (``myrmb_data.iqa.criteria``) against the stored ``q``, per task, per distortion type, with 95%
   bootstrap intervals resampled over references.
"""

from __future__ import annotations

import dataclasses
import platform
import sys
import time
from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from myrmb_data import __version__
from myrmb_data.core.errors import MyRMBError, require_extra, setting
from myrmb_data.core.fileio import check_csv, require_file
from myrmb_data.core.progress import no_stage
from myrmb_data.iqa.base import VIEW_POOLS, Method, MethodOptions
from myrmb_data.iqa.config import EvalConfig
from myrmb_data.iqa.criteria import bootstrap, criteria, normalise
from myrmb_data.iqa.registry import get_method
from myrmb_data.iqa.weights import locate
from myrmb_data.store import DatasetFile
from myrmb_data.tasks import TASKS, task_spec

MAX_PREDICTIONS_BYTES = 64 << 20


@dataclass
class Rows:
    """The evaluated rows of one task and split."""

    index: np.ndarray  # row numbers in the file
    sample_id: np.ndarray
    ref_id: np.ndarray
    distortion: np.ndarray
    level: np.ndarray
    q: np.ndarray


def select_rows(f: DatasetFile, task: str, split: str | None, include_references: bool) -> Rows:
    idx = f.rows(task, split, include_references)
    meta = f.index(task).iloc[idx]
    return Rows(
        idx,
        meta["sample_id"].to_numpy(str),
        meta["ref_id"].to_numpy(),
        meta["distortion"].to_numpy(str),
        meta["level"].to_numpy(),
        f.column(task, "q", idx).astype(np.float64),
    )


def relabel(rows: Rows, path: Path, task: str) -> Rows:
    """``rows`` restricted to the samples of ``task`` that the labels CSV ``path`` holds, with its q."""
    path = check_csv(path, "labels CSV")
    try:
        df = pd.read_csv(path, dtype={"task": str, "sample_id": str}, keep_default_na=False)
        mine = df.loc[df["task"] == task]
        q = dict(zip(mine["sample_id"], pd.to_numeric(mine["q"])))
    except (KeyError, ValueError, pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise MyRMBError(f"{path}: not a labels CSV with columns task,sample_id,q ({exc})") from None
    dup = mine["sample_id"][mine["sample_id"].duplicated(keep=False)].unique()
    if len(dup):  # which of two labels is the sample's? neither: the file is refused
        raise MyRMBError(
            f"{path}: {len(dup)} {task}-level sample ids appear more than once (first: {', '.join(dup[:5])})"
        )
    values = np.array(list(q.values()), np.float64)
    if not np.all(np.isfinite(values)) or np.any((values < 0) | (values > 1)):
        raise MyRMBError(f"{path}: q must be finite and within [0, 1]")
    keep = np.array([s in q for s in rows.sample_id], bool)
    if not keep.any():
        raise MyRMBError(f"{path}: no label for any {task}-level sample of this split")
    return Rows(
        rows.index[keep],
        rows.sample_id[keep],
        rows.ref_id[keep],
        rows.distortion[keep],
        rows.level[keep],
        np.array([q[s] for s in rows.sample_id[keep]], np.float64),
    )


def method_scores(
    f: DatasetFile,
    task: str,
    rows: Rows,
    method_name: str,
    opts: MethodOptions,
    view_pool: str = "mean",
    progress=None,
) -> np.ndarray:
    """Raw per-sample scores of ``method_name`` on ``rows``, pooled over the task's views."""
    method = get_method(method_name)
    if method.requires is not None:
        require_extra(*method.requires, f"method {method.name!r}")
    for key in method.weights(opts):
        locate(key, opts.weights_dir)  # a missing file stops here, before any work
    if view_pool not in VIEW_POOLS:
        raise MyRMBError(f"unknown view pool {view_pool!r}; valid: {', '.join(VIEW_POOLS)}")
    scorer = method.make(opts)
    if method.scope == "sample":
        return scorer.score_samples(f.path, task, rows.index, progress)
    views = task_spec(task).views
    ref_row = f.reference_rows(task)
    per_view = np.empty((len(views), len(rows.index)))
    for r in np.unique(rows.ref_id):
        mine = np.flatnonzero(rows.ref_id == r)
        file_rows = rows.index[mine]
        ref = ref_row[int(r)]
        lo, hi = min(file_rows.min(), ref), max(file_rows.max(), ref) + 1
        for vi, v in enumerate(views):
            block = f.block(task, [f"images/{v}"], lo, hi)[f"images/{v}"]
            dist = block[file_rows - lo]
            if method.kind == "fr":
                per_view[vi, mine] = scorer.score_group(block[ref - lo], dist)
            else:
                per_view[vi, mine] = scorer.score(dist)
        if progress:
            progress(1)
    if np.isposinf(per_view).any():
        finite = per_view[np.isfinite(per_view)]
        per_view[np.isposinf(per_view)] = finite.max() if finite.size else 0.0
    return (
        per_view.mean(0)
        if view_pool == "mean"
        else (per_view.min(0) if method.higher_is_better else per_view.max(0))
    )


def read_predictions(path: Path, rows: Rows, others: Collection[str] = ()) -> np.ndarray:
    """Scores from a ``sample_id,score`` CSV, in the order of ``rows``; refused with counts and examples.

    The file holds exactly the ids of ``rows``, or also some of ``others`` (the dataset's other ids, which
    are ignored: one file of every sample scores each task and split)."""
    path = require_file(path)
    check_csv(path, "predictions CSV", MAX_PREDICTIONS_BYTES)
    try:
        df = pd.read_csv(path, dtype={"sample_id": str, "score": str}, keep_default_na=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, ValueError) as exc:
        raise MyRMBError(
            f"{path}: not a readable CSV ({type(exc).__name__}: {str(exc).strip()[:120]})"
        ) from None
    if list(df.columns) != ["sample_id", "score"]:
        raise MyRMBError(
            f"{path}: columns must be exactly sample_id,score; got {','.join(map(str, df.columns))}"
        )
    scores = pd.to_numeric(df["score"], errors="coerce").to_numpy(np.float64)
    ids = df["sample_id"].to_numpy(str)

    def few(items) -> str:
        items = list(items)
        return ", ".join(map(str, items[:5])) + (" ..." if len(items) > 5 else "")

    wanted = set(rows.sample_id)
    scored = np.array([i in wanted for i in ids], bool)  # rows not asked for are ignored, scores and all
    bad = ~np.isfinite(scores) & scored
    if bad.any():
        raise MyRMBError(f"{path}: {bad.sum()} non-numeric or non-finite scores (first: {few(ids[bad])})")
    dup = pd.Series(ids).duplicated(keep=False).to_numpy()
    if dup.any():
        raise MyRMBError(
            f"{path}: {len(set(ids[dup]))} duplicated sample ids (first: {few(dict.fromkeys(ids[dup]))})"
        )
    unknown = [i for i in ids if i not in wanted and i not in others]
    if unknown:
        where = "in this dataset" if others else "for this task and split"
        raise MyRMBError(f"{path}: {len(unknown)} unknown sample ids {where} (first: {few(unknown)})")
    got = dict(zip(ids, scores))
    missing = [i for i in rows.sample_id if i not in got]
    if len(missing) == len(rows.sample_id):
        hint = "; --task and --split choose what is scored" if others else ""  # eval-iqa's file of any rows
        raise MyRMBError(
            f"{path}: no scores for any of the {len(missing)} samples of this task and split "
            f"(first: {few(missing)}){hint}"
        )
    if missing:
        raise MyRMBError(f"{path}: {len(missing)} sample ids missing (first: {few(missing)})")
    return np.array([got[i] for i in rows.sample_id])


def check_scores(raw: np.ndarray, name: str) -> None:
    """Scores that the criteria are defined on: finite, not all equal, a span a float can hold."""
    if not np.isfinite(raw).all():
        raise MyRMBError(f"{name}: {int((~np.isfinite(raw)).sum())} scores are NaN or infinite")
    with np.errstate(over="ignore"):
        span = np.ptp(raw)
    if not np.isfinite(span):
        raise MyRMBError(
            f"{name}: the scores span more than a float can hold ({raw.min():g} .. {raw.max():g})"
        )
    if span == 0:
        raise MyRMBError(
            f"{name}: all {len(raw)} scores are equal ({raw[0]:g}): a constant predictor has no correlation "
            "with the labels"
        )


def score_report(
    raw: np.ndarray,
    higher_is_better: bool,
    rows: Rows,
    fit: str,
    n_boot: int,
    seed: int = 0,
    progress=None,
    *,
    unit_scale: bool = False,
    normalisation: str = "paper",
) -> dict:
    pred, applied = normalise(raw, higher_is_better, unit_scale, normalisation)
    out = {
        "normalisation": {"mode": normalisation, "applied": applied},
        "n": int(len(pred)),
        "references": int(len(np.unique(rows.ref_id))),
        "criteria": criteria(pred, rows.q, fit),
    }
    if n_boot:
        out["intervals"] = bootstrap(
            pred, rows.q, rows.ref_id, n=n_boot, seed=seed, fit=fit, progress=progress
        )
    per_type = {}
    for name in dict.fromkeys(rows.distortion):
        sel = rows.distortion == name
        if sel.sum() >= 3 and np.ptp(rows.q[sel]) > 0 and np.ptp(pred[sel]) > 0:
            per_type[name] = {"n": int(sel.sum()), **criteria(pred[sel], rows.q[sel], fit)}
    out["per_type"] = per_type
    return out


def _method_raw(f, task: str, rows, cfg: EvalConfig, spec: Method, stage) -> tuple[np.ndarray, str]:
    """(the method's scores, the result's name); ``spec`` is ``cfg.method``'s declaration."""
    units = len(rows.index) if spec.scope == "sample" else len(np.unique(rows.ref_id))
    with stage(f"{cfg.method} {task}", units) as step:
        raw = method_scores(f, task, rows, cfg.method, cfg.opts, cfg.view_pool, step)
    name = cfg.method
    if spec.scope == "sample" and cfg.opts.checkpoint is not None:
        name = f"{cfg.method}:{Path(cfg.opts.checkpoint).name}"
    return raw, name


def _predictions_raw(f, predictions: Path, everything, rows, any_rows: bool) -> np.ndarray:
    """The scores of a predictions file, which covers the whole split; only the (relabelled) ``rows``
    are scored."""
    others = {i for t in f.tasks for i in f.index(t)["sample_id"]} if any_rows else ()
    raw = read_predictions(predictions, everything, others)
    return raw[np.isin(everything.index, rows.index)]


def _device_text(opts: MethodOptions) -> str:
    if opts.device != "cpu":
        return opts.device
    # the threads of the library that scored: torch's where the method loaded it, else OpenCV's
    torch = sys.modules.get("torch")
    threads = torch.get_num_threads() if torch is not None else cv2.getNumThreads()
    return f"cpu ({platform.processor() or platform.machine()}, {threads} threads)"


@dataclass
class Scored:
    """One task's scored rows and what the report needs to know of their scores."""

    rows: Rows
    raw: np.ndarray
    higher_is_better: bool
    name: str  # the result's: the method's, or the predictions file's
    unit_scale: bool  # on the labels' [0, 1] scale already (``criteria.normalise``)
    digest: str  # of the build scored


def _scores(dataset: Path, task: str, cfg: EvalConfig, *, stage, any_rows: bool) -> Scored:
    with DatasetFile(dataset, complete=True) as f:
        rows = everything = select_rows(f, task, cfg.rows_split, cfg.include_references)
        if cfg.labels is not None:
            rows = relabel(rows, cfg.labels, task)
        if len(rows.index) < 3:
            raise MyRMBError(f"{dataset}: only {len(rows.index)} {task}-level samples in split {cfg.split!r}")
        if cfg.method is not None:
            spec = get_method(cfg.method)
            raw, name = _method_raw(f, task, rows, cfg, spec, stage)
            return Scored(rows, raw, spec.higher_is_better, name, spec.unit_scale, f.digest)
        raw = _predictions_raw(f, cfg.predictions, everything, rows, any_rows)
        on_scale = bool(np.all((raw >= 0) & (raw <= 1)))  # q-hat is on the labels' scale
        return Scored(rows, raw, cfg.higher_is_better, Path(cfg.predictions).name, on_scale, f.digest)


def evaluate(
    dataset: Path,
    task: str,
    cfg: EvalConfig | None = None,
    *,
    any_rows: bool = False,
    stage=None,
    keep_scores: bool = False,
    **settings,
) -> dict:
    """One task's result: the method's (or the predictions') criteria against q, with metadata.

    ``cfg`` says what is scored and how (``EvalConfig``); ``settings`` are its fields for a caller that
    names them instead (``evaluate(path, "high", method="psnr", n_boot=0)``), or change ``cfg``'s.
    A predictions file holds exactly the scored rows, or with ``any_rows`` (``eval-iqa``) any of the
    dataset's samples besides them (the rest are ignored; the leaderboard wants exactly its split's).
    ``cfg.labels`` (a ``task,sample_id,q`` CSV, e.g. a second judge's from ``myrmb judge-agreement
    --out``) replaces the stored q on the rows it labels. ``stage`` (``StageTimer.stage``) shows progress;
    ``keep_scores`` adds ``"scores"``, the rows' ``sample_id,score`` (a DataFrame, not JSON)."""
    cfg = EvalConfig(**settings) if cfg is None else dataclasses.replace(cfg, **settings)
    stage, task, start = stage or no_stage, task_spec(task).name, time.perf_counter()
    s = _scores(dataset, task, cfg, stage=stage, any_rows=any_rows)
    check_scores(s.raw, s.name)
    with stage(f"bootstrap {task}", cfg.n_boot) as step:
        report = score_report(
            s.raw,
            s.higher_is_better,
            s.rows,
            cfg.fit,
            cfg.n_boot,
            progress=step,
            unit_scale=s.unit_scale,
            normalisation=cfg.normalisation,
        )
    bad = [k for k, v in report["criteria"].items() if not np.isfinite(v)]
    if bad:
        raise MyRMBError(f"{s.name}: {', '.join(bad)} not finite on these scores; nothing to report")
    return {
        "method": s.name,
        "task": task,
        "split": cfg.split,
        **report,
        **{"fit": cfg.fit, "view_pool": cfg.view_pool, "include_references": cfg.include_references},
        **({"labels": str(cfg.labels)} if cfg.labels is not None else {}),
        "higher_is_better": s.higher_is_better,
        "options": {k: getattr(cfg.opts, k) for k in get_method(cfg.method).options} if cfg.method else {},
        "dataset_digest": s.digest,
        "toolkit_version": __version__,
        "device": _device_text(cfg.opts),
        "seconds": round(time.perf_counter() - start, 2),
        **({"scores": pd.DataFrame({"sample_id": s.rows.sample_id, "score": s.raw})} if keep_scores else {}),
    }


def predicted_tasks(dataset: Path, predictions: Path) -> list[str]:
    """The tasks of the dataset that a predictions file scores any sample of (``predict-iqa`` writes one
    task's), so that ``--task both`` scores just those; every task where the file names none."""
    path = check_csv(predictions, "predictions CSV", MAX_PREDICTIONS_BYTES)
    try:
        ids = set(pd.read_csv(path, usecols=["sample_id"], dtype=str, keep_default_na=False)["sample_id"])
    except (ValueError, pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError):
        return list(TASKS)  # read_predictions says what is wrong with the file
    with DatasetFile(dataset, complete=True) as f:
        found = [t for t in f.tasks if not ids.isdisjoint(f.index(t)["sample_id"])]
    return found or list(TASKS)


def tasks_to_score(
    task: str, method: str | None, checkpoints: dict[str, Path], predicted: list[str] | None = None
) -> list[tuple[str, Path | None]]:
    """(task, checkpoint) pairs that ``eval-iqa --task`` asks for, checked before any work: the method
    and fit exist, and a learned method has a checkpoint per task (``both``: the tasks it has one for;
    with a predictions file, ``predicted``: the tasks it scores)."""
    spec = get_method(method) if method is not None else None
    tasks = list(TASKS) if task == "both" else [task_spec(task).name]
    if task == "both" and predicted is not None:
        tasks = [t for t in tasks if t in predicted]
    if spec is not None and spec.checkpoint:
        tasks = [t for t in tasks if t in checkpoints] if task == "both" else tasks
        missing = [t for t in tasks if t not in checkpoints]
        if missing or not tasks:
            wanted = missing[0] if missing else " or ".join(TASKS)
            raise MyRMBError(
                f"{setting('method', method)} needs {setting('checkpoint')} of a {wanted}-level IQA model"
            )
    return [(t, checkpoints.get(t)) for t in tasks]


def per_sample_scores(
    dataset: Path, task: str, method: str, split: str | None = "test", opts: MethodOptions | None = None
) -> pd.DataFrame:
    """``sample_id,score`` of a method (the raw scores; a predictions file for the leaderboard)."""
    with DatasetFile(dataset) as f:
        rows = select_rows(f, task, split, False)
        raw = method_scores(f, task, rows, method, opts or MethodOptions())
    return pd.DataFrame({"sample_id": rows.sample_id, "score": raw})


FEW_REFERENCES = 10  # a bootstrap over fewer resamples too few distinct groups to mean much


def format_result(r: dict) -> str:
    """One line per result: the four criteria with their bootstrap intervals."""
    c, ci = r["criteria"], r.get("intervals", {})

    def cell(k: str) -> str:
        return f"{c[k]:.4f}" + (f" [{ci[k][0]:.3f}, {ci[k][1]:.3f}]" if k in ci else "")

    few = ci and r.get("references", FEW_REFERENCES) < FEW_REFERENCES
    refs = f", {r['references']} references: the intervals say little" if few else ""
    head = f"{r['method']} {r['task']} ({r['split']}, n={r['n']}{refs})"
    return f"{head}: PLCC {cell('plcc')}  SRCC {cell('srcc')}  KRCC {cell('krcc')}  RMSE {cell('rmse')}"
