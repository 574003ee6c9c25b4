"""``myrmb experiment decision``: the paper's decision-making comparison, reproduced on a build.

For each task with an IQA checkpoint, each variant (baseline, quality, confidence) and the
quality-embedding run (confidence + ``--quality-embedding``) is trained with the same seeds; every run is
scored on the same fixed test subset. Written to ``--out``:

- ``runs.csv``: one row per run (task, variant, embedding, seed, test metric, best val loss, seconds);
- ``decision_table.md/.csv``: accuracy (high) and MAE (low) per variant, mean +- std over seeds
  (the paper's decision table), below the input-blind constant predictor on the same test subset;
- ``quality_embedding.md/.csv``: the framework with and without the quality embedding;
- ``quality_groups.csv/.png``: the test samples cut into five equal groups by their stored q (bad, poor,
  fair, good, excellent), accuracy or MAE per group and variant, mean and std over seeds.

Each finished run is also kept in ``.decision.progress.json`` there, with what the experiment was run on
(dataset digest, IQA checkpoints, preset, seeds, device): a killed experiment continues with ``resume``,
which trains only the runs it had not finished (each run is seeded by itself, so the tables are those an
uninterrupted experiment writes). The file is removed once the tables are written; ``experiment.json``
then records the same setup with the training preset, where the runs trained (device, precision,
processes, CPU threads), the toolkit and library versions, and the summary.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from myrmb_data import __version__
from myrmb_data.core.errors import MyRMBError, setting
from myrmb_data.core.fileio import atomic_target, check_folder, read_json
from myrmb_data.core.versions import library_versions
from myrmb_data.learning.confidence import (
    VARIANTS,
    DecisionConfig,
    IQAFeatures,
    constant_baseline,
    train_decision,
)
from myrmb_data.store import dataset_digest
from myrmb_data.tasks import TASKS
from myrmb_data.tasks.presets import get_decision_preset

GROUPS = ("bad", "poor", "fair", "good", "excellent")
PROGRESS = ".decision.progress.json"
METRIC = {t: spec.metric for t, spec in TASKS.items()}  # the decision metric per task (TaskSpec)


def runs_plan(tasks: list[str]) -> list[tuple[str, str, bool]]:
    return [(t, v, False) for t in tasks for v in VARIANTS] + [(t, "confidence", True) for t in tasks]


def quality_groups(q: np.ndarray) -> np.ndarray:
    """Group 0..4 of each sample: five equal-count groups by q, lowest first (ties by position)."""
    order = np.argsort(q, kind="stable")
    groups = np.empty(len(q), np.int64)
    groups[order] = np.arange(len(q)) * len(GROUPS) // len(q)
    return groups


def _run_id(task: str, variant: str, qe: bool, seed: int) -> str:
    return f"{task}/{variant}{'+qe' if qe else ''}/{seed}"


def _finished_runs(out: Path, setup: dict, resume: bool, force: bool) -> dict[str, dict]:
    """The runs an interrupted experiment in ``out`` finished (with ``resume``); refuses to mix setups and
    to pass over an interrupted experiment silently."""
    path = out / PROGRESS
    if not path.is_file():
        if resume:
            raise MyRMBError(f"{out}: no interrupted experiment to resume (no {PROGRESS})")
        return {}
    try:
        saved = read_json(path, "progress file of an interrupted experiment")
    except MyRMBError as exc:
        raise MyRMBError(f"{exc}; pass {setting('force', True)} to start over") from None
    try:
        runs = {r["id"]: r for r in saved["runs"]}
        if not isinstance(saved["setup"], dict) or not all(
            isinstance(r["record"], dict)
            and isinstance(r["groups"], list)
            and isinstance(r.get("trained_on", {}), dict)
            for r in runs.values()
        ):
            raise ValueError("not the layout this toolkit writes")
    except (ValueError, KeyError, TypeError) as exc:
        raise MyRMBError(
            f"{path}: not a readable progress file ({exc}); pass {setting('force', True)} to start over"
        ) from None
    if not resume:
        if force:
            return {}
        of = f" of {saved['total']}" if "total" in saved else ""  # the interrupted experiment's plan
        raise MyRMBError(
            f"{out}: holds an interrupted experiment ({len(runs)}{of} runs finished); "
            f"pass {setting('resume', True)} to continue it or {setting('force', True)} to start over"
        )
    if saved["setup"] != setup:
        diff = sorted(k for k in setup if saved["setup"].get(k) != setup[k])
        raise MyRMBError(
            f"{path}: the interrupted experiment was run with another {', '.join(diff)}; "
            f"resume it with its own, or pass {setting('force', True)} to start over"
        )
    return runs


def _write(path: Path, text: str) -> None:
    with atomic_target(path, force=True) as tmp:
        tmp.write_text(text)


def _md(df: pd.DataFrame) -> str:
    cols = list(df.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines) + "\n"


OUTPUTS = tuple(
    f"{stem}.{ext}"
    for stem, exts in (
        ("runs", ("csv",)),
        ("decision_table", ("csv", "md")),
        ("quality_embedding", ("csv", "md")),
        ("quality_groups", ("csv", "png")),
        ("experiment", ("json",)),
    )
    for ext in exts
)


def run_experiment(
    dataset: Path,
    checkpoints: dict[str, Path],
    out: Path,
    *,
    preset: str = "cpu",
    seeds: int = 3,
    device: str = "cpu",
    log=print,
    progress=None,
    force: bool = False,
    resume: bool = False,
) -> dict:
    """Every variant with the same seeds; the tables and figure in ``out`` (an earlier experiment's files
    there are refused without ``force``, before any training; ``resume`` continues an interrupted one)."""
    out = Path(out)
    tasks = [t for t in TASKS if t in checkpoints]
    features = {t: IQAFeatures(checkpoints[t], dataset, t) for t in tasks}
    # what a resumed experiment must share with the one it continues
    setup = {
        "dataset_digest": dataset_digest(dataset),
        "iqa_sha256": {t: features[t].sha256 for t in tasks},
        "preset": preset,
        "seeds": seeds,
        "device": str(device),
    }
    plan = [(t, v, qe, seed) for t, v, qe in runs_plan(tasks) for seed in range(seeds)]
    finished = _finished_runs(out, setup, resume, force)
    # an interrupted experiment's runs.csv is its own partial output, not an earlier result to protect
    check_folder(
        out, [n for n in OUTPUTS if not (resume and n == "runs.csv")], force, [dataset, *checkpoints.values()]
    )
    constant = {t: constant_baseline(dataset, t, get_decision_preset(preset, t)) for t in tasks}
    if finished:
        log(f"resuming: {len(finished)} of {len(plan)} runs finished before the stop")
    done = _train_runs(
        dataset, out, plan, finished, setup=setup, features=features, log=log, progress=progress
    )
    groups = [g for run in done for g in run["groups"]]
    runs = pd.DataFrame([run["record"] for run in done])
    _write(out / "runs.csv", runs.to_csv(index=False))
    summary = _write_tables(out, runs, tasks, constant, seeds)
    _write_groups(out, groups, tasks)
    meta = _experiment_json(
        dataset,
        setup,
        done,
        features=features,
        checkpoints=checkpoints,
        resumed=len(finished),
        summary=summary,
    )
    _write(out / "experiment.json", json.dumps(meta, indent=2, allow_nan=False) + "\n")
    (out / PROGRESS).unlink(missing_ok=True)
    return {"runs": runs, "summary": summary}


def _train_runs(
    dataset: Path, out: Path, plan: list, finished: dict, *, setup: dict, features: dict, log, progress
) -> list[dict]:
    """Every run of ``plan`` (those in ``finished`` taken as they are), in order; after each one trained,
    the progress file and runs.csv so far are rewritten, so a stop loses at most the run in progress."""
    done: list[dict] = []
    for task, variant, qe, seed in plan:
        rid = _run_id(task, variant, qe, seed)
        run = finished.get(rid)
        if run is None:
            cfg = DecisionConfig(task, variant, qe)
            tr = get_decision_preset(setup["preset"], task)
            device = setup["device"]
            res = train_decision(dataset, cfg, tr, seed=seed, iqa=features[task], device=device, log=log)
            run = _run_record(rid, cfg, seed, res)
        done.append(run)
        if rid not in finished:
            _write(out / PROGRESS, json.dumps({"setup": setup, "total": len(plan), "runs": done}) + "\n")
            so_far = pd.DataFrame([r["record"] for r in done])  # in case of a stop
            _write(out / "runs.csv", so_far.to_csv(index=False))
        if progress:
            progress(1)
    return done


def _experiment_json(
    dataset: Path,
    setup: dict,
    done: list[dict],
    *,
    features: dict,
    checkpoints: dict,
    resumed: int,
    summary: dict,
) -> dict:
    """experiment.json: what the experiment ran on and with, and its summary."""
    preset, seeds, tasks = setup["preset"], setup["seeds"], list(features)
    meta = {
        "dataset": str(dataset),
        "dataset_digest": setup["dataset_digest"],
        "preset": preset,
        "training": {t: get_decision_preset(preset, t).to_dict() for t in tasks},
        "seeds": seeds,
        # every distinct (device, precision, processes, CPU threads) the runs trained on, resumed ones too
        "trained_on": [
            json.loads(k)
            for k in sorted({json.dumps(r["trained_on"], sort_keys=True) for r in done if "trained_on" in r})
        ],
        "iqa_checkpoints": {
            t: {"path": str(p), "sha256": features[t].sha256} for t, p in checkpoints.items()
        },
        "runs_resumed": resumed,
        "toolkit_version": __version__,
        "libraries": library_versions(),
        "summary": summary,
    }
    return meta


def _run_record(rid: str, cfg: DecisionConfig, seed: int, res: dict) -> dict:
    """One finished run as the progress file and the tables keep it: its row of runs.csv, what it
    trained on, and its mean decision metric per quality group."""
    m = METRIC[cfg.task]
    g = quality_groups(res["test_q"])
    return {
        "id": rid,
        "record": {
            "task": cfg.task,
            "variant": cfg.variant,
            "quality_embedding": cfg.quality_embedding,
            "seed": seed,
            m: float(res["test"][m]),
            "test_nll": float(res["test"]["nll"]),
            "best_val_loss": float(res["best_val_loss"]),
            "n_test": int(res["test"]["n"]),
            "seconds": float(res["seconds"]),
        },
        "trained_on": res["trained_on"],
        "groups": [
            {
                "task": cfg.task,
                "variant": cfg.variant + ("+qe" if cfg.quality_embedding else ""),
                "seed": seed,
                "group": GROUPS[k],
                "value": float(res["per_sample"][g == k].mean()),
            }
            for k in range(len(GROUPS))
        ],
    }


def _cell(sel: pd.DataFrame, m: str) -> str:
    return f"{sel[m].mean():.4f} ± {sel[m].std(ddof=1):.4f}" if len(sel) > 1 else f"{sel[m].mean():.4f}"


def _write_tables(out: Path, runs: pd.DataFrame, tasks: list[str], constant: dict, seeds: int) -> dict:
    """decision_table and quality_embedding (.csv and .md); returns the summary (mean, std per variant)."""
    summary: dict = {}
    # the floor every variant must clear: the input-blind predictor on the same test subset
    table = [{"variant": "constant predictor (majority skill / median action)"}]
    for t in tasks:
        table[0][f"{t} {METRIC[t]}"] = f"{constant[t]:.4f}"
        summary.setdefault(t, {})["constant"] = {"mean": constant[t], "std": 0.0}
    for v in VARIANTS:
        row = {
            "variant": {
                "baseline": "Luo et al. (c = 1)",
                "quality": "quality as c (no generator)",
                "confidence": "confidence generator (ours)",
            }[v]
        }
        for t in tasks:
            sel = runs[(runs.task == t) & (runs.variant == v) & ~runs.quality_embedding]
            row[f"{t} {METRIC[t]}"] = _cell(sel, METRIC[t])
            summary.setdefault(t, {})[v] = {
                "mean": float(sel[METRIC[t]].mean()),
                # one seed has no spread: JSON's null, as the tables' "± 0.0000" is no measurement of it
                "std": float(sel[METRIC[t]].std(ddof=1)) if len(sel) > 1 else None,
            }
        table.append(row)
    over = f"mean ± std over {seeds} seeds" if seeds > 1 else "one seed, so no spread"
    head = f"Test subset, {over} (accuracy: higher is better; MAE: lower is better)."
    floor = (
        " The constant predictor is fitted on the train split without looking at any input; a variant "
        "that does not beat it has learnt nothing from the images."
    )
    dt = pd.DataFrame(table)
    _write(out / "decision_table.csv", dt.to_csv(index=False))
    _write(out / "decision_table.md", head + floor + "\n\n" + _md(dt))
    qe_rows = []
    for qe in (False, True):
        row = {"variant": "confidence" + (" + quality embedding" if qe else "")}
        for t in tasks:
            sel = runs[(runs.task == t) & (runs.variant == "confidence") & (runs.quality_embedding == qe)]
            row[f"{t} {METRIC[t]}"] = _cell(sel, METRIC[t])
        qe_rows.append(row)
    qt = pd.DataFrame(qe_rows)
    _write(out / "quality_embedding.csv", qt.to_csv(index=False))
    _write(out / "quality_embedding.md", head + "\n\n" + _md(qt))
    return summary


def _write_groups(out: Path, groups: list[dict], tasks: list[str]) -> None:
    """quality_groups.csv (mean and std over seeds per task, variant and quality group) and its figure."""
    gdf = pd.DataFrame(groups)
    agg = gdf.groupby(["task", "variant", "group"], sort=False)["value"].agg(["mean", "std"]).reset_index()
    _write(out / "quality_groups.csv", agg.to_csv(index=False))
    _plot_groups(agg, tasks, out / "quality_groups.png")


def _plot_groups(agg: pd.DataFrame, tasks: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    fig, axes = plt.subplots(1, len(tasks), figsize=(6 * len(tasks), 3.8), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        sub = agg[agg.task == task]
        variants = list(dict.fromkeys(sub.variant))
        width = 0.8 / len(variants)
        x = np.arange(len(GROUPS))
        for i, v in enumerate(variants):
            s = sub[sub.variant == v].set_index("group").reindex(GROUPS)
            ax.bar(x + i * width, s["mean"], width, yerr=s["std"].fillna(0), label=v, capsize=2)
        ax.set_xticks(x + width * (len(variants) - 1) / 2, GROUPS)
        ax.set_title(f"{task}-level task")
        better = "higher" if TASKS[task].higher_is_better else "lower"
        ax.set_ylabel(f"{METRIC[task]} ({better} is better)")
        ax.set_xlabel("test samples by quality q (five equal groups)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    with atomic_target(path, force=True) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
