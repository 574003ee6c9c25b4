"""``myrmb eval-iqa``'s request: an ``EvalConfig`` on one task or every task, the checkpoints of the
learned methods by task, and where the results and each task's scores are written; ``run_eval``
scores it with ``evaluate``."""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.fileio import atomic_target, check_writable
from myrmb_data.iqa.config import EvalConfig
from myrmb_data.iqa.evaluate import evaluate, predicted_tasks, tasks_to_score


@dataclass(frozen=True)
class EvalRequest:
    """What ``myrmb eval-iqa`` asks for: ``cfg`` on one task or both, and where the results go."""

    dataset: Path
    cfg: EvalConfig
    task: str = "both"
    checkpoints: tuple[Path, ...] = ()  # with method "learned": one IQA checkpoint per task
    out: Path | None = None  # the result JSON
    scores_out: Path | None = None  # the per-sample scores, sample_id,score (one file per task)
    force: bool = False


def scores_paths(scores_out: Path, tasks: list[str]) -> dict[str, Path]:
    """Where ``eval-iqa --scores-out`` writes each task's scores: the path itself for one task, else
    one file per task beside it (``p.csv`` -> ``p-high.csv``, ``p-low.csv``), one task's each as
    ``submit`` takes them."""
    scores_out = Path(scores_out)
    if len(tasks) == 1:
        return {tasks[0]: scores_out}
    return {t: scores_out.with_name(f"{scores_out.stem}-{t}{scores_out.suffix or '.csv'}") for t in tasks}


def written_files(req: EvalRequest, results: list[dict]) -> list[Path]:
    """The files ``run_eval(req)`` wrote: the result JSON, then the scores per task."""
    scores = scores_paths(req.scores_out, [r["task"] for r in results]) if req.scores_out else {}
    return [*([req.out] if req.out else []), *scores.values()]


def checkpoints_by_task(paths) -> dict[str, Path]:
    """task -> IQA checkpoint, read from each checkpoint's own config (two of one task are refused)."""
    out: dict[str, Path] = {}
    if not paths:
        return out
    from myrmb_data.iqa.learned import read_iqa_checkpoint

    for p in paths:
        t = read_iqa_checkpoint(p)[0]["config"]["task"]
        if t in out:
            raise MyRMBError(f"{p}: a second {t}-level checkpoint (the first: {out[t]})")
        out[t] = Path(p)
    return out


def run_eval(req: EvalRequest, stage=None) -> list[dict]:
    """Every task's result of ``req``; with ``req.out`` also written there as JSON, with
    ``req.scores_out`` each task's per-sample scores as CSV (every output checked first)."""
    cfg = req.cfg
    inputs = [req.dataset, cfg.predictions, cfg.labels, *req.checkpoints]
    if req.out is not None:
        check_writable(req.out, req.force, inputs)
    predicted = predicted_tasks(req.dataset, cfg.predictions) if cfg.predictions is not None else None
    plan = tasks_to_score(req.task, cfg.method, checkpoints_by_task(req.checkpoints), predicted)
    csvs = scores_paths(req.scores_out, [t for t, _ in plan]) if req.scores_out is not None else {}
    for path in csvs.values():  # nor over the result JSON
        check_writable(path, req.force, [*inputs, req.out])
    results = [
        evaluate(
            req.dataset,
            t,
            cfg,
            opts=replace(cfg.opts, checkpoint=ckpt),
            any_rows=True,
            stage=stage,
            keep_scores=bool(csvs),
        )
        for t, ckpt in plan
    ]
    for r in results if csvs else ():
        with atomic_target(csvs[r["task"]], req.force, [*inputs, req.out]) as tmp:
            r.pop("scores").to_csv(tmp, index=False)
    if req.out is not None:
        payload = results[0] if len(results) == 1 else results
        with atomic_target(req.out, req.force, inputs) as tmp:
            tmp.write_text(json.dumps(payload, indent=2, allow_nan=False) + "\n")
    return results
