"""``myrmb eval-iqa``: score an IQA method (or a file of predictions) against MyRMB's quality labels.

1. Scores: a full-reference method compares each view with the same view of its reference; a
   no-reference method scores each view; a sample's score is the mean (or, with ``view_pool="min"``, the
   worst) over its views, on the method's own scale.
2. Normalisation exactly as the paper: min-max over the evaluated samples, flipped for lower-is-better
   methods. References are left out by default; with ``include_references`` a reference scores against
   itself, and an infinite PSNR (identical images) is set to the largest finite PSNR evaluated, so that
   references tie with the best distorted sample instead of stretching the scale.
3. Criteria (``myrmb_data.criteria``) against the stored ``q``, per task, per distortion type, with 95%
   bootstrap intervals resampled over references.
"""

from __future__ import annotations

import contextlib
import platform
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import pandas as pd
import torch

from myrmb_data import __version__
from myrmb_data.criteria import FITS, bootstrap, criteria, minmax
from myrmb_data.errors import MyRMBError, require_extra
from myrmb_data.iqa.registry import MethodOptions, get_method
from myrmb_data.iqa.weights import locate
from myrmb_data.store import KIND_DATASET, SPLITS, decode, open_complete, open_file
from myrmb_data.tasks import TASKS, task_spec

VIEW_POOLS = ("mean", "min")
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


def select_rows(f: h5py.File, task: str, split: str | None, include_references: bool) -> Rows:
    if split is not None and split not in SPLITS:
        raise MyRMBError(f"unknown split {split!r}; valid splits: {', '.join(SPLITS)}")
    g = f[task]
    level = g["level"][()]
    mask = np.ones(len(level), bool) if split is None else decode(g["split"][()]) == split
    if not include_references:
        mask &= level > 0
    idx = np.flatnonzero(mask)
    return Rows(
        idx,
        decode(g["sample_id"][()])[idx],
        g["ref_id"][()][idx],
        decode(g["distortion"][()])[idx],
        level[idx],
        g["q"][()][idx].astype(np.float64),
    )


def method_scores(
    f: h5py.File,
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
        return scorer.score_samples(Path(f.filename), task, rows.index, progress)
    g = f[task]
    views = task_spec(task).views
    all_level, all_ref = g["level"][()], g["ref_id"][()]
    per_view = np.empty((len(views), len(rows.index)))
    for r in np.unique(rows.ref_id):
        mine = np.flatnonzero(rows.ref_id == r)
        file_rows = rows.index[mine]
        (ref_row,) = np.flatnonzero((all_ref == r) & (all_level == 0))
        lo, hi = min(file_rows.min(), ref_row), max(file_rows.max(), ref_row) + 1
        for vi, v in enumerate(views):
            block = g[f"images/{v}"][lo:hi]
            dist = block[file_rows - lo]
            if method.kind == "fr":
                per_view[vi, mine] = scorer.score_group(block[ref_row - lo], dist)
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


def read_predictions(path: Path, rows: Rows) -> np.ndarray:
    """Scores from a ``sample_id,score`` CSV, in the order of ``rows``; refused with counts and examples."""
    path = Path(path)
    if not path.is_file():
        raise MyRMBError(f"{path}: no such file")
    if path.stat().st_size > MAX_PREDICTIONS_BYTES:
        raise MyRMBError(f"{path}: larger than {MAX_PREDICTIONS_BYTES >> 20} MiB")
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

    bad = ~np.isfinite(scores)
    if bad.any():
        raise MyRMBError(f"{path}: {bad.sum()} non-numeric or non-finite scores (first: {few(ids[bad])})")
    dup = pd.Series(ids).duplicated(keep=False).to_numpy()
    if dup.any():
        raise MyRMBError(
            f"{path}: {len(set(ids[dup]))} duplicated sample ids (first: {few(dict.fromkeys(ids[dup]))})"
        )
    wanted = set(rows.sample_id)
    unknown = [i for i in ids if i not in wanted]
    if unknown:
        raise MyRMBError(
            f"{path}: {len(unknown)} unknown sample ids for this task and split (first: {few(unknown)})"
        )
    got = dict(zip(ids, scores))
    missing = [i for i in rows.sample_id if i not in got]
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
    raw: np.ndarray, higher_is_better: bool, rows: Rows, fit: str, n_boot: int, seed: int = 0, progress=None
) -> dict:
    pred = minmax(raw, higher_is_better)
    out = {"n": int(len(pred)), "criteria": criteria(pred, rows.q, fit)}
    if n_boot:
        out["intervals"] = bootstrap(pred, rows.q, rows.ref_id, n_boot, seed, fit, progress=progress)
    per_type = {}
    for name in dict.fromkeys(rows.distortion):
        sel = rows.distortion == name
        if sel.sum() >= 3 and np.ptp(rows.q[sel]) > 0 and np.ptp(pred[sel]) > 0:
            per_type[name] = {"n": int(sel.sum()), **criteria(pred[sel], rows.q[sel], fit)}
    out["per_type"] = per_type
    return out


@contextlib.contextmanager
def _no_stage(name: str, total: int | None = None) -> Iterator[Callable[[int], None]]:
    yield lambda n=1: None


def evaluate(
    dataset: Path,
    task: str,
    *,
    method: str | None = None,
    predictions: Path | None = None,
    split: str | None = "test",
    opts: MethodOptions | None = None,
    include_references: bool = False,
    view_pool: str = "mean",
    fit: str = "none",
    n_boot: int = 1000,
    higher_is_better: bool = True,
    stage=None,
) -> dict:
    """One task's result: the method's (or the predictions') criteria against q, with metadata.

    ``stage`` (``progress.StageTimer.stage``) shows the scoring and the bootstrap as progress bars.
    """
    if (method is None) == (predictions is None):
        raise MyRMBError("give exactly one of --method and --predictions")
    if fit not in FITS:
        raise MyRMBError(f"unknown fit {fit!r}; valid: {', '.join(FITS)}")
    if view_pool not in VIEW_POOLS:
        raise MyRMBError(f"unknown view pool {view_pool!r}; valid: {', '.join(VIEW_POOLS)}")
    opts = opts or MethodOptions()
    stage = stage or _no_stage
    task = task_spec(task).name
    start = time.perf_counter()
    with open_complete(dataset) as f:
        rows = select_rows(f, task, split, include_references)
        if len(rows.index) < 3:
            raise MyRMBError(f"{dataset}: only {len(rows.index)} {task}-level samples in split {split!r}")
        digest = f.attrs.get("content_digest")
        if method is not None:
            spec = get_method(method)
            units = len(rows.index) if spec.scope == "sample" else len(np.unique(rows.ref_id))
            with stage(f"{method} {task}", units) as step:
                raw = method_scores(f, task, rows, method, opts, view_pool, step)
            hib, name = spec.higher_is_better, method
            if spec.scope == "sample" and opts.checkpoint is not None:
                name = f"{method}:{Path(opts.checkpoint).name}"
        else:
            raw = read_predictions(predictions, rows)
            hib, name = higher_is_better, Path(predictions).name
    check_scores(raw, name)
    with stage(f"bootstrap {task}", n_boot) as step:
        report = score_report(raw, hib, rows, fit, n_boot, progress=step)
    bad = [k for k, v in report["criteria"].items() if not np.isfinite(v)]
    if bad:
        raise MyRMBError(f"{name}: {', '.join(bad)} not finite on these scores; nothing to report")
    return {
        "method": name,
        "task": task,
        "split": split or "all",
        **report,
        "fit": fit,
        "view_pool": view_pool,
        "include_references": include_references,
        "higher_is_better": hib,
        "options": {"net": opts.net} if method == "lpips" else {},
        "dataset_digest": digest,
        "toolkit_version": __version__,
        "device": opts.device
        if opts.device != "cpu"
        else f"cpu ({platform.processor() or platform.machine()}, {torch.get_num_threads()} threads)",
        "seconds": round(time.perf_counter() - start, 2),
    }


def tasks_to_score(
    task: str, method: str | None, checkpoints: dict[str, Path]
) -> list[tuple[str, Path | None]]:
    """(task, checkpoint) pairs that ``eval-iqa --task`` asks for, checked before any work: the method
    and fit exist, and a learned method has a checkpoint per task (``both``: the tasks it has one for)."""
    if method is not None:
        get_method(method)
    tasks = list(TASKS) if task == "both" else [task_spec(task).name]
    if method == "learned":
        tasks = [t for t in tasks if t in checkpoints] if task == "both" else tasks
        missing = [t for t in tasks if t not in checkpoints]
        if missing or not tasks:
            raise MyRMBError(
                f"--method learned needs --checkpoint of a {(missing or ['high or low'])[0]}-level IQA model"
            )
    return [(t, checkpoints.get(t)) for t in tasks]


def per_sample_scores(
    dataset: Path, task: str, method: str, split: str | None = "test", opts: MethodOptions | None = None
) -> pd.DataFrame:
    """``sample_id,score`` of a method (the raw scores; a predictions file for the leaderboard)."""
    with open_file(dataset, KIND_DATASET) as f:
        rows = select_rows(f, task, split, False)
        raw = method_scores(f, task, rows, method, opts or MethodOptions())
    return pd.DataFrame({"sample_id": rows.sample_id, "score": raw})
