"""Summaries of a built dataset: ``myrmb info`` and ``myrmb stats`` (the paper's statistics figures)."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

import numpy as np
import pandas as pd

from myrmb_data.core.fileio import atomic_folder, atomic_target, check_folder
from myrmb_data.stats.competence import SAME_HARM, format_judge, judge_report, num, spearman
from myrmb_data.store import DatasetFile
from myrmb_data.tasks import TASKS, task_spec


def dataset_info(path: Path) -> dict:
    with DatasetFile(path) as f:
        attrs = f.attrs
        rep = {
            k: attrs.get(k)
            for k in (
                "schema_version",
                "toolkit_version",
                "source",
                "seed",
                "precision",
                "content_digest",
                "versions",
                "jpeg_encoder",
                "complete",
            )
        }
        rep["preset"] = (attrs.get("preset") or {}).get("name")
        rep["tasks"] = {}
        for task in f.tasks:
            idx = f.index(task)
            dist, level, split = idx["distortion"], idx["level"], idx["split"]
            pol = (attrs.get("policies") or {}).get(task, {})
            rep["tasks"][task] = {
                "samples": int(len(level)),
                "references": int((level == 0).sum()),
                "splits": {s: int((split == s).sum()) for s in np.unique(split)},
                "types": {d: int((dist == d).sum()) for d in dict.fromkeys(dist)},
                "levels": {int(v): int((level == v).sum()) for v in np.unique(level)},
                "policy_sha256": pol.get("sha256"),
                "policy_metrics": pol.get("metrics"),
            }
    return rep


def cell_table(path: Path, task: str) -> pd.DataFrame:
    """One row per (type, level) and for the references: mean ED, and the frozen policy's decision
    metric (``TaskSpec.metric``: accuracy or MAE)."""
    from scipy import stats as scipy_stats  # not at import: `myrmb info` imports this module, and only counts

    metric = task_spec(task).metric
    with DatasetFile(path) as f:
        df = f.index(task)[["distortion", "level"]].assign(ed=f.column(task, "ed"))
        df[metric] = f.decision_score(task)
    groups = df.groupby(["distortion", "level"], sort=False)
    table = groups.mean().reset_index()
    table.insert(2, "n", groups.size().values)
    for col in ("ed", metric):  # the half-width of the mean's 95% t-interval over the cell's samples
        sem = groups[col].sem().to_numpy()
        table[f"{col}_ci95"] = sem * scipy_stats.t.ppf(0.975, np.maximum(table["n"].to_numpy() - 1, 1))
    return table


def label_checks(table: pd.DataFrame, task: str) -> dict:
    """Spearman(mean ED, harm: accuracy drop or MAE rise) over the distorted cells; ED monotonic
    within types."""
    spec = task_spec(task)
    ref = table[table.level == 0].iloc[0]
    cells = table[table.level > 0]
    harm = spec.harm(ref[spec.metric], cells[spec.metric])
    rho = spearman(cells["ed"].to_numpy(), np.asarray(harm))  # NaN where the harm is constant
    mono = {}
    for name, grp in cells.groupby("distortion", sort=False):
        ed = grp.sort_values("level")["ed"].to_numpy()
        mono[name] = bool(np.all(np.diff(ed) > 0))
    return {
        "metric": spec.metric,
        "reference": float(ref[spec.metric]),
        "spearman_ed_vs_harm": rho,
        "ed_rises_with_level": mono,
    }


def plot_cells(
    table: pd.DataFrame, task: str, column: str, ylabel: str, path: Path, force: bool = False
) -> None:
    """One line per distortion type over levels 0 (the references) to 5."""
    import matplotlib

    matplotlib.use("Agg")
    matplotlib.rcParams["svg.hashsalt"] = "myrmb"  # the SVG's element ids: the same on every run
    import matplotlib.pyplot as plt

    from myrmb_data.distortions import DISTORTIONS

    ref = table[table.level == 0].iloc[0]
    fig, ax = plt.subplots(figsize=(6, 3.8), dpi=120)
    for name, grp in table[table.level > 0].groupby("distortion", sort=False):
        grp = grp.sort_values("level")
        label = f"{name}: {DISTORTIONS[name].description}" if name in DISTORTIONS else name
        ax.errorbar(
            [0, *grp.level],
            [ref[column], *grp[column]],
            yerr=[ref[f"{column}_ci95"], *grp[f"{column}_ci95"]],
            marker="o",
            capsize=3,
            label=label,
        )
    ax.set_xlabel("distortion level (0 = reference)")
    ax.set_ylabel(ylabel)
    ax.set_title(f"{TASKS[task].description}: means with 95% intervals", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    for fmt in FIGURE_FORMATS:
        with atomic_target(path.with_suffix(f".{fmt}"), force) as tmp:
            fig.savefig(tmp, format=fmt, metadata=_FIXED_METADATA[fmt])
    plt.close(fig)


FIGURE_FORMATS = ("png", "svg", "pdf")  # a raster for viewing, vectors for papers
# no creation date or version in the files, so that the same build gives the same figures
_FIXED_METADATA = {
    "png": {"Software": None},
    "svg": {"Date": None, "Creator": None},
    "pdf": {"CreationDate": None},
}


def stats_files() -> list[str]:
    plots = [f"{t}_{n}.{fmt}" for t, s in TASKS.items() for n in (s.metric, "ed") for fmt in FIGURE_FORMATS]
    return [f"{t}_cells.csv" for t in TASKS] + plots + ["stats.json", "judge.json"]


def _nulls(obj):
    """NaN (a correlation over too few cells, say) as JSON null: files stay valid JSON."""
    if isinstance(obj, dict):
        return {k: _nulls(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_nulls(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def write_stats(path: Path, out_dir: Path, force: bool = False) -> dict:
    """The paper's statistics figures (policy accuracy or MAE, and mean ED, per type and level): PNG, CSV."""
    out_dir = Path(out_dir)
    with DatasetFile(path):  # a file that is not a dataset is refused before the folder is made
        pass
    check_folder(out_dir, stats_files(), force, [path], create=False)
    # everything is read before anything is written: a damaged file leaves no folder, no half of one
    tables = {task: cell_table(path, task) for task in TASKS}
    report = {task: label_checks(table, task) for task, table in tables.items()}
    judge = judge_report(path)
    # a new folder appears whole or not at all (a killed run leaves none); into an existing one (a user's,
    # with other files) each file is replaced whole
    fresh = not out_dir.exists()
    with atomic_folder(out_dir, inputs=[path]) if fresh else contextlib.nullcontext(out_dir) as folder:
        for task, table in tables.items():
            with atomic_target(folder / f"{task}_cells.csv", force) as tmp:
                table.to_csv(tmp, index=False, float_format="%.6g")
            spec = task_spec(task)
            plot_cells(
                table, task, spec.metric, spec.metric_label, folder / f"{task}_{spec.metric}.png", force
            )
            plot_cells(table, task, "ed", "mean Euclidean distance (ED)", folder / f"{task}_ed.png", force)
        with atomic_target(folder / "stats.json", force) as tmp:
            tmp.write_text(json.dumps(_nulls(report), indent=2, allow_nan=False))
        with atomic_target(folder / "judge.json", force) as tmp:
            tmp.write_text(json.dumps(_nulls(judge), indent=2, allow_nan=False))
    return {"tasks": report, "judge": judge}


def format_info(path: Path, rep: dict) -> list[str]:
    """``dataset_info`` as the lines ``myrmb info`` prints."""
    lines = [
        f"{path}: schema {rep['schema_version']}, toolkit {rep['toolkit_version']}, "
        f"source {rep['source'].get('source')}, preset {rep['preset']}, seed {rep['seed']}",
        f"content digest {rep['content_digest']}",
    ]
    for task, t in rep["tasks"].items():
        lines.append(
            f"{task}: {t['samples']} samples ({t['references']} references); splits "
            + ", ".join(f"{k} {v}" for k, v in t["splits"].items())
        )
        lines.append("  types: " + ", ".join(f"{k} {v}" for k, v in t["types"].items()))
        lines.append(
            "  levels: " + ", ".join(f"{k} {v}" for k, v in t["levels"].items()) + " (0: references)"
        )
        held = ", ".join(f"{k.replace('_', ' ')} {_short(v)}" for k, v in (t["policy_metrics"] or {}).items())
        lines.append(f"  judge sha256 {t['policy_sha256']}; held out: {held or 'not recorded'}")
    return lines


def _short(value: object) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def format_checks(report: dict) -> list[str]:
    """``write_stats``'s label checks and judge report as the lines ``myrmb stats`` prints."""
    lines = []
    for task, r in report["tasks"].items():
        mono = ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in r["ed_rises_with_level"].items())
        lines.append(
            f"{task}: reference {r['metric']} {r['reference']:.4f}; Spearman(mean ED, "
            f"{TASKS[task].harm_label}) over the 25 cells = "
            f"{num(r['spearman_ed_vs_harm'], why=SAME_HARM)}; "
            f"ED rises with level: {mono}"
        )
    return lines + format_judge(report["judge"])
