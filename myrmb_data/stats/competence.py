"""The frozen reference policy is MyRMB's judge: how competent it is, what its labels mean per sample, and
how far a second judge agrees with them.

- ``competence``: on the clean references, the judge's decision metric against trivial predictors:
  accuracy with recall per skill against the majority skill (high level); action MAE against the median
  action and against a z-only predictor (per-bin mean action over 10 quantile bins of z), both fitted on
  the train split's references and scored, like the judge, on the val and test references (low level).
- ``meaning``: per distorted sample, whether ED tracks harm to the decision: the AUC of ED for "the
  judge's decision goes from right to wrong" (high; among samples whose reference it decided right);
  the Spearman of ED with the rise of the judge's action error over its reference's and the AUC of ED
  for "the distortion at least doubles the judge's action error" (low), each beside
  the same figure for PSNR (negated: lower PSNR, more harm); per cell, the Spearman of mean ED with the
  harm over the distorted cells and the worst cell's harm.
- ``reliability`` (a panel build, ``--judges K``): as human IQA datasets report their raters', the
  split-half agreement of the panel (even-numbered judges against odd-numbered ones, each half's label
  made as the build makes the panel's) per sample and per cell, its Spearman-Brown step-up to the whole
  panel, and the mean Spearman between two judges.
- ``agreement`` (``myrmb judge-agreement``): a second, independently trained judge re-labels a seeded
  subset of references; the per-sample and per-cell Spearman of its ED with the build's, like the
  inter-rater agreement a human IQA dataset reports. It can write the second judge's labels (``q``
  normalised over the subset as the build normalises its own) for ``eval-iqa --labels``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from myrmb_data.core import kernels
from myrmb_data.core.errors import MyRMBError
from myrmb_data.core.seeding import shuffled
from myrmb_data.store import JUDGE_PREFIX, DatasetFile, panel_ed, q_from_ed
from myrmb_data.tasks import task_spec
from myrmb_data.tasks.heads import Categorical

Z_BINS = 10


def auc(score: np.ndarray, positive: np.ndarray) -> float:
    """Area under the ROC curve of ``score`` for ``positive`` (Mann-Whitney U); NaN without both classes."""
    pos, neg = score[positive], score[~positive]
    if not len(pos) or not len(neg):
        return float("nan")
    from scipy import stats as sps  # here: importing it takes most of a second `myrmb info` does not need

    u = sps.mannwhitneyu(pos, neg, alternative="two-sided").statistic
    return float(u / (len(pos) * len(neg)))


def harmful(rise: np.ndarray, clean: np.ndarray) -> np.ndarray:
    """The low level's harmful distortions: the action error's ``rise`` over the reference's is more than
    the ``clean`` error itself, i.e. the distortion at least doubles the error (the high level's flips)."""
    return rise > clean


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    if len(a) < 3 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return float("nan")
    from scipy import stats as sps

    return float(sps.spearmanr(a, b).statistic)


def _held_out(idx: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Rows of the train split's references, and of the val and test references."""
    refs = idx["level"].to_numpy() == 0
    train = refs & (idx["split"].to_numpy() == "train")
    return np.flatnonzero(train), np.flatnonzero(refs & ~train)


def competence(f: DatasetFile, task: str) -> dict:
    """The judge's clean decisions against the trivial predictors (see the module docstring)."""
    spec = task_spec(task)
    idx = f.index(task)
    fit, held = _held_out(idx)
    score = f.decision_score(task)
    label = f.column(task, spec.label)
    if isinstance(spec.head, Categorical):
        classes, noun = spec.head.classes, spec.head.noun
        refs = np.concatenate([fit, held])
        counts = np.bincount(label[fit].astype(int), minlength=len(classes))
        return {
            "references": int(len(refs)),
            "accuracy": float(score[refs].mean()),
            "recall": {
                s: float(score[refs][label[refs] == k].mean()) if (label[refs] == k).any() else None
                for k, s in enumerate(classes)
            },
            "noun": noun,
            f"majority_{noun}": classes[int(counts.argmax())],
            "majority_accuracy": float((label[refs] == counts.argmax()).mean()),
        }
    z = f.column(task, "z")
    median = np.median(label[fit], axis=0)
    edges = np.quantile(z[fit], np.linspace(0, 1, Z_BINS + 1)[1:-1])
    bins_fit, bins_held = np.digitize(z[fit], edges), np.digitize(z[held], edges)
    means = np.stack(
        [label[fit][bins_fit == b].mean(0) if (bins_fit == b).any() else median for b in range(Z_BINS)]
    )
    return {
        "references": int(len(held)),
        "mae": float(score[held].mean()),
        "median_action_mae": float(np.abs(label[held] - median).mean()),
        "z_only_mae": float(np.abs(label[held] - means[bins_held]).mean()),
    }


def meaning(f: DatasetFile, task: str, psnr: np.ndarray) -> dict:
    """Whether ED tracks harm per sample (and, for comparison, PSNR: one value per file row, NaN for
    references) and per cell."""
    spec = task_spec(task)
    idx = f.index(task)
    level = idx["level"].to_numpy()
    ref_row = f.reference_rows(task)
    base = np.array([ref_row[int(r)] for r in idx["ref_id"]])
    score, ed = f.decision_score(task), f.column(task, "ed").astype(np.float64)
    harm = spec.harm(score[base], score)  # per row, against its own reference
    dist = level > 0
    out: dict = {}
    if isinstance(spec.head, Categorical):
        eligible = dist & (score[base] == 1.0)  # the judge was right on the reference
        flipped = score[eligible] == 0.0
        out["right_to_wrong"] = int(flipped.sum())
        out["auc_ed"] = auc(ed[eligible], flipped)
        out["auc_psnr"] = auc(-psnr[eligible], flipped)
    else:
        out["spearman_ed_error_rise"] = spearman(ed[dist], harm[dist])
        out["spearman_psnr_error_rise"] = spearman(-psnr[dist], harm[dist])
        # as the high level's flips: the distortions that harm the decision, its error at least doubled.
        # A distortion that moves the action by less than the clean error raises or lowers that error
        # about equally often, so the Spearman above mixes those coin tosses into the ranking.
        worse = harmful(harm[dist], score[base][dist])
        out["harmful"] = int(worse.sum())
        out["auc_ed_harmful"] = auc(ed[dist], worse)
        out["auc_psnr_harmful"] = auc(-psnr[dist], worse)
    cells = pd.DataFrame({"cell": idx["distortion"] + "/" + idx["level"].astype(str), "ed": ed, "m": score})
    cells = cells[dist].groupby("cell").mean()
    reference = float(score[level == 0].mean())
    cell_harm = spec.harm(reference, cells["m"].to_numpy())
    worst = int(np.argmax(cell_harm))
    out["cells_spearman_ed_harm"] = spearman(cells["ed"].to_numpy(), cell_harm)
    out["worst_cell"] = {
        "cell": str(cells.index[worst]),
        spec.metric: float(cells["m"].iloc[worst]),
        "reference": reference,
        "harm": float(cell_harm[worst]),
        "relative": float(cell_harm[worst] / reference) if reference else None,
    }
    return out


def spearman_brown(r: float, factor: float = 2.0) -> float:
    """The reliability of a panel ``factor`` times the size of one whose reliability is ``r``."""
    return float(factor * r / (1 + (factor - 1) * r)) if np.isfinite(r) else float("nan")


def reliability(f: DatasetFile, task: str) -> dict | None:
    """A panel build's split-half reliability of ``task``'s labels (None for a one-judge build)."""
    k = f.judges
    if k < 2:
        return None
    idx = f.index(task)
    distorted = idx["level"].to_numpy() > 0
    eds = np.stack([f.column(task, f"{JUDGE_PREFIX}{j}").astype(np.float64) for j in range(k)], axis=1)
    halves = [panel_ed(eds[:, h::2], distorted)[distorted] for h in (0, 1)]
    cells = idx[distorted][["distortion", "level"]].assign(a=halves[0], b=halves[1])
    means = cells.groupby(["distortion", "level"])[["a", "b"]].mean()
    per_sample = spearman(*halves)
    per_cell = spearman(means["a"].to_numpy(), means["b"].to_numpy())
    pairs = [spearman(eds[distorted, i], eds[distorted, j]) for i in range(k) for j in range(i + 1, k)]
    return {
        "judges": k,
        "split_half_per_sample": per_sample,
        "split_half_per_cell": per_cell,
        # the step-up from half the panel to all of it (the halves differ by one judge when k is odd)
        "spearman_brown_per_sample": spearman_brown(per_sample),
        "spearman_brown_per_cell": spearman_brown(per_cell),
        "mean_pairwise_spearman": float(np.mean(pairs)),
        "noise_ceiling": noise_ceiling(spearman_brown(per_sample)),
    }


def noise_ceiling(reliability: float) -> float:
    """The SRCC an ideal predictor (one that knows the noise-free quality) could reach against labels of
    this reliability: the labels correlate with the noise-free quality at its square root (classical
    test theory's attenuation, as the noise ceilings of neural and rater data are computed)."""
    return float(np.sqrt(reliability)) if np.isfinite(reliability) and reliability >= 0 else float("nan")


def judge_report(path: Path, psnr: dict[str, np.ndarray] | None = None) -> dict:
    """``competence`` and ``meaning`` of both tasks of a build. PSNR per row is computed here (the
    registry's ``psnr``) unless given."""
    from myrmb_data.iqa.evaluate import per_sample_scores

    report = {}
    with DatasetFile(path, complete=True) as f:
        for task in f.tasks:
            if psnr is None or task not in psnr:
                # per_sample_scores scores the distorted rows of every split, in file order
                scores = per_sample_scores(path, task, "psnr", split=None)
                values = np.full(f.count(task), np.nan)
                values[f.rows(task, include_references=False)] = scores["score"].to_numpy()
            else:
                values = psnr[task]
            report[task] = {"competence": competence(f, task), "meaning": meaning(f, task, values)}
            panel = reliability(f, task)
            if panel is not None:
                report[task]["reliability"] = panel
    return report


SAME_HARM = "the harm is the same in every cell"


def num(v: float | None, spec: str = ".3f", why: str = "") -> str:
    """A figure as ``myrmb stats`` prints it: ``undefined`` (and why) where it has no value, never nan."""
    if v is None or not np.isfinite(v):
        return f"undefined ({why})" if why else "undefined"
    return format(v, spec)


def format_judge(report: dict) -> list[str]:
    """The judge report as the lines ``myrmb stats`` prints; a figure a small or constant build does not
    define (an AUC with no flips, a correlation with a constant) says so instead of printing nan."""
    lines = []
    for task, r in report.items():
        c, m = r["competence"], r["meaning"]
        if "accuracy" in c:
            recall = ", ".join(f"{k} {v:.2f}" if v is not None else f"{k} -" for k, v in c["recall"].items())
            lines.append(
                f"{task} judge: clean accuracy {c['accuracy']:.3f} (recall {recall}); "
                f"majority {c['noun']} ({c['majority_' + c['noun']]}) {c['majority_accuracy']:.3f}"
            )
            none = "no flips" if not m["right_to_wrong"] else "every decision flips"
            lines.append(
                f"  per sample: AUC for right -> wrong ({m['right_to_wrong']} flips): "
                f"ED {num(m['auc_ed'], why=none)}, PSNR {num(m['auc_psnr'], why=none)}"
            )
        else:
            lines.append(
                f"{task} judge: clean MAE {c['mae']:.4f}; median action {c['median_action_mae']:.4f}; "
                f"z only {c['z_only_mae']:.4f}"
            )
            flat = "a constant"
            lines.append(
                f"  per sample: Spearman with the rise of the action error: ED "
                f"{num(m['spearman_ed_error_rise'], why=flat)}, "
                f"PSNR {num(m['spearman_psnr_error_rise'], why=flat)}"
            )
            none = "no harmful samples" if not m["harmful"] else "every sample harmful"
            lines.append(
                f"  per sample: AUC for harmful distortions (the action error at least doubles; "
                f"{m['harmful']} samples): ED {num(m['auc_ed_harmful'], why=none)}, "
                f"PSNR {num(m['auc_psnr_harmful'], why=none)}"
            )
        w = m["worst_cell"]
        lines.append(
            f"  per cell: Spearman(mean ED, harm) {num(m['cells_spearman_ed_harm'], why=SAME_HARM)}; "
            f"worst cell {w['cell']}: "
            f"harm {w['harm']:.4f} ({100 * (w['relative'] or 0):.0f}% of the reference's)"
        )
        if "reliability" in r:
            p = r["reliability"]
            lines.append(
                f"  panel of {p['judges']} judges: split-half Spearman per sample "
                f"{num(p['split_half_per_sample'])} (Spearman-Brown, whole panel: "
                f"{num(p['spearman_brown_per_sample'])}), per cell {num(p['split_half_per_cell'])} "
                f"({num(p['spearman_brown_per_cell'])}); "
                f"two judges agree at {num(p['mean_pairwise_spearman'])}"
            )
            if "noise_ceiling" in p:
                lines.append(
                    f"  noise ceiling: an ideal predictor reaches SRCC {num(p['noise_ceiling'])} against "
                    "these labels (the square root of the whole panel's reliability)"
                )
    return lines


# --- a second judge ---------------------------------------------------------------------------------------


def agreement_rows(f: DatasetFile, task: str, references: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The seeded references ``judge-agreement`` re-labels (sorted ref ids) and their rows in the file."""
    ref_id = f.index(task)["ref_id"].to_numpy()
    ref_ids = np.unique(ref_id)
    chosen = np.sort(ref_ids[shuffled(len(ref_ids), references, seed, "judge-agreement", task)])
    return chosen, np.flatnonzero(np.isin(ref_id, chosen))


def agreement(
    path: Path,
    policies: dict[str, Path],
    *,
    references: int = 200,
    seed: int = 0,
    device: str = "cpu",
    out: Path | None = None,
    force: bool = False,
    stage=None,
) -> dict:
    """Re-label ``references`` seeded references per task with the judges ``policies`` (task ->
    checkpoint, or a list of them: an independent panel, whose label is made as a panel build's,
    ``panel_ed`` over the subset); the per-sample and per-cell Spearman of their ED with the build's.
    With ``out``, a CSV ``task,sample_id,ed,q`` of the second judge's (or panel's) labels."""
    from myrmb_data.build.dataset import checkpoint_list
    from myrmb_data.core.fileio import atomic_target, check_writable
    from myrmb_data.core.progress import no_stage
    from myrmb_data.judges.reference import load_checkpoint

    kernels.require_pinned()  # labels as the build's judges did
    inputs = [path, *(p for v in policies.values() for p in checkpoint_list(v))]
    if out is not None:
        check_writable(out, force, inputs)
    stage = stage or no_stage
    report, tables = {}, []
    with DatasetFile(path, complete=True) as f:
        # the second judge labels the way the build's judge did: same precision and thread count
        threads = int(f.attrs.get("label_threads", 2))
        precision = str(f.attrs.get("precision", "fp32"))
        for task, ckpts in policies.items():
            ckpts = checkpoint_list(ckpts)
            own = {j["sha256"] for j in (f.attrs.get("panel") or {}).get(task, [])}
            own.add((f.attrs.get("policies") or {}).get(task, {}).get("sha256"))
            idx = f.index(task)
            chosen, rows = agreement_rows(f, task, references, seed)
            eds, shas = [], []
            for ckpt in ckpts:
                policy, _, sha = load_checkpoint(ckpt, task)
                if sha in own:
                    raise MyRMBError(f"{ckpt}: a {task}-level judge that labelled {path}; give another")
                with stage(
                    f"relabel {task}" + (f" ({len(shas) + 1}/{len(ckpts)})" if len(ckpts) > 1 else ""),
                    len(chosen),
                ) as step:
                    eds.append(_relabel(f, task, policy, idx, chosen, rows, precision, threads, device, step))
                shas.append(sha)
            distorted = idx["level"].to_numpy()[rows] > 0
            ed2 = eds[0] if len(eds) == 1 else panel_ed(np.stack(eds, axis=1), distorted)
            sha = shas[0] if len(shas) == 1 else shas
            table = idx.iloc[rows][["sample_id", "distortion", "level"]].assign(
                ed=f.column(task, "ed", rows).astype(np.float64), ed2=ed2
            )
            report[task] = _agreement(table, sha, len(chosen))
            q2, _, _ = q_from_ed(ed2)  # normalised over the subset as the build normalises its rows
            tables.append(pd.DataFrame({"task": task, "sample_id": table["sample_id"], "ed": ed2, "q": q2}))
    if out is not None:
        with atomic_target(out, force, inputs) as tmp:
            pd.concat(tables).to_csv(tmp, index=False, float_format="%.8g")
    return report


def _relabel(f, task, policy, idx, chosen, rows, precision, threads, device, step) -> np.ndarray:
    """One judge's ED of the file ``rows`` (the references ``chosen`` and their distorted versions)."""
    from myrmb_data.build.dataset import run_policy

    ref_of_row = idx["ref_id"].to_numpy()[rows]
    ref_row = f.reference_rows(task)
    ed = np.empty(len(rows))
    for r in chosen:
        mine = np.flatnonzero(ref_of_row == r)
        arrays = next(f.blocks(task, policy.input_keys, rows[mine], size=len(mine)))
        _, emb = run_policy(policy, arrays, precision, threads, device=device)
        base = int(np.flatnonzero(rows[mine] == ref_row[int(r)])[0])
        ed[mine] = np.linalg.norm(emb - emb[base], axis=1)
        step(1)
    return ed


def _agreement(table: pd.DataFrame, sha: str | list[str], n_refs: int) -> dict:
    dist = table[table.level > 0]
    cells = dist.groupby(["distortion", "level"])[["ed", "ed2"]].mean()
    return {
        "second_judge_sha256": sha,
        "references": n_refs,
        "samples": int(len(dist)),
        "spearman_per_sample": spearman(dist["ed"].to_numpy(), dist["ed2"].to_numpy()),
        "spearman_per_cell": spearman(cells["ed"].to_numpy(), cells["ed2"].to_numpy()),
    }


def _who(r: dict) -> str:
    sha = r["second_judge_sha256"]
    return f"an independent panel of {len(sha)} judges" if isinstance(sha, list) else "a second judge"


def format_agreement(report: dict) -> list[str]:
    return [
        f"{task}: {_who(r)} on {r['references']} references ({r['samples']} distorted samples): "
        f"Spearman of ED per sample {r['spearman_per_sample']:.3f}, per cell {r['spearman_per_cell']:.3f}"
        for task, r in report.items()
    ]
