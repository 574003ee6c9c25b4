"""Whether a panel build's label tracks the harm to the panel's decisions (``myrmb panel-harm``).

A build stores judge 0's decisions only, so ``judge.meaning`` measures the panel's label against the
harm to one judge's decisions, while the label averages every judge's ED, each of which follows its own
judge's decisions. Here every judge of the panel decides the rows again and the label is measured against
their mean harm, beside judge 0's on the same rows.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from myrmb_data.core import kernels
from myrmb_data.core.errors import MyRMBError
from myrmb_data.stats.competence import agreement_rows, auc, harmful, num, spearman
from myrmb_data.store import DatasetFile
from myrmb_data.tasks import task_spec
from myrmb_data.tasks.heads import Categorical


def panel_meaning(
    path: Path, policies: dict | None = None, *, references: int | None = None, seed: int = 0, stage=None
) -> dict:
    """Whether a panel build's label tracks the harm to the panel's decisions, not judge 0's alone: every
    judge of the panel decides every row (``references`` seeded references per task, all with None; the
    judges are found by their SHA-256 among the shipped judges and the cache, or given in ``policies``,
    task -> checkpoints in panel order), and per task the criteria of ``meaning`` are computed against
    the judges' mean harm (low: the mean rise of their action errors, harmful where it exceeds their mean
    clean error; high: the share of judges that go from right to wrong, among rows whose reference every
    judge decided right, positive where most do), beside the same figures for judge 0 on the same rows."""
    from myrmb_data.core.progress import no_stage

    kernels.require_pinned()
    stage, report = stage or no_stage, {}
    with DatasetFile(path, complete=True) as f:
        threads = int(f.attrs.get("label_threads", 2))
        for task, judges in (f.attrs.get("panel") or {}).items():
            given = (policies or {}).get(task)
            scores = _panel_scores(f, task, judges, given, references, seed, threads, stage)
            report[task] = _panel_criteria(f, task, *scores)
    if not report:
        raise MyRMBError(f"{path}: labelled by one judge per task; the panel's harm needs a panel build")
    return report


def _find_judge(task: str, sha: str, given: Path | None) -> Path:
    from myrmb_data.core.fileio import file_sha256
    from myrmb_data.judges import frozen
    from myrmb_data.judges.reference import cache_dir

    if given is not None:
        return Path(given)
    for row in frozen.status():
        if row["sha256"] == sha and row["state"] == "ok":
            return Path(row["path"])
    for p in sorted(cache_dir().glob(f"{task}-*.pt")):
        if file_sha256(p) == sha:
            return p
    raise MyRMBError(
        f"the {task}-level judge {sha[:16]} is neither shipped nor cached here; give it as {task}=CHECKPOINT"
    )


def _panel_scores(f, task, judges, given, references, seed, threads, stage):
    """(rows, each judge's decision score per row: judges x rows); judge 0's as the file stores it."""
    import torch

    from myrmb_data.build.dataset import checkpoint_list, run_policy
    from myrmb_data.core.fileio import file_sha256
    from myrmb_data.judges.reference import load_checkpoint

    spec, idx = task_spec(task), f.index(task)
    rows = np.arange(len(idx)) if references is None else agreement_rows(f, task, references, seed)[1]
    given = checkpoint_list(given)
    if given and len(given) != len(judges):
        raise MyRMBError(f"the {task}-level panel has {len(judges)} judges; {len(given)} checkpoints given")
    if given and file_sha256(given[0]) != judges[0]["sha256"]:
        raise MyRMBError(f"{given[0]}: not judge 0 of the {task}-level panel")
    label = torch.from_numpy(f.column(task, spec.label, rows))
    scores = [f.decision_score(task)[rows]]
    for j, judge in enumerate(judges[1:], start=1):
        ckpt = _find_judge(task, judge["sha256"], given[j] if given else None)
        policy, _, sha = load_checkpoint(ckpt, task)
        if sha != judge["sha256"]:
            raise MyRMBError(f"{ckpt}: not judge {j} of the {task}-level panel (sha256 {sha[:16]})")
        score = np.empty(len(rows))
        with stage(f"judge {j} decides {task}", len(rows)) as step:
            for a in range(0, len(rows), 512):
                part = rows[a : a + 512]
                arrays = next(f.blocks(task, policy.input_keys, part, size=len(part)))
                out, _ = run_policy(policy, arrays, "fp32", threads)
                decision = spec.head.decide(torch.from_numpy(out))
                score[a : a + len(part)] = spec.head.score(decision, label[a : a + len(part)]).numpy()
                step(len(part))
        scores.append(score)
    return rows, np.stack(scores)


def _panel_criteria(f: DatasetFile, task: str, rows: np.ndarray, scores: np.ndarray) -> dict:
    spec, idx = task_spec(task), f.index(task).iloc[rows]
    ref_row = f.reference_rows(task)
    where = {int(r): i for i, r in enumerate(rows)}
    base = np.array([where[ref_row[int(r)]] for r in idx["ref_id"]])
    dist = idx["level"].to_numpy() > 0
    ed = f.column(task, "ed", rows).astype(np.float64)
    harm = spec.harm(scores[:, base], scores)  # judges x rows, each against its own reference
    out: dict = {"references": int((~dist).sum()), "samples": int(dist.sum()), "judges": len(scores)}
    for who, h, clean in (("judge_0", harm[:1], scores[:1, base]), ("panel", harm, scores[:, base])):
        if isinstance(spec.head, Categorical):
            eligible = dist & (clean == 1.0).all(0)
            flipped = (h[:, eligible] > 0).mean(0) > 0.5  # most judges go from right to wrong
            out[who] = {"auc_ed_right_to_wrong": auc(ed[eligible], flipped), "positives": int(flipped.sum())}
        else:
            mean_harm = h.mean(0)
            worse = harmful(mean_harm[dist], clean.mean(0)[dist])
            out[who] = {
                "spearman_ed_error_rise": spearman(ed[dist], mean_harm[dist]),
                "auc_ed_harmful": auc(ed[dist], worse),
                "positives": int(worse.sum()),
            }
        cells = pd.DataFrame({"cell": idx["distortion"] + "/" + idx["level"].astype(str), "ed": ed})
        cells = cells.assign(harm=h.mean(0))[dist].groupby("cell").mean()
        out[who]["cells_spearman_ed_harm"] = spearman(cells["ed"].to_numpy(), cells["harm"].to_numpy())
    return out


def format_panel_meaning(report: dict) -> list[str]:
    lines = []
    for task, r in report.items():
        n = f"{r['samples']} distorted samples of {r['references']} references"
        lines.append(f"{task}: {r['judges']} judges decide {n}")
        for who in ("judge_0", "panel"):
            m = r[who]
            figures = ", ".join(f"{k} {num(v)}" if isinstance(v, float) else f"{k} {v}" for k, v in m.items())
            lines.append(f"  against {'judge 0' if who == 'judge_0' else 'the panel'}'s harm: {figures}")
    return lines
