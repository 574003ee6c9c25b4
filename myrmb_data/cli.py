"""The ``myrmb`` command line. Commands parse, call one function of the package, and print."""

from __future__ import annotations

import dataclasses
import importlib
import json
import signal
import sys
from pathlib import Path
from typing import Literal

import typer

from myrmb_data.devices import DEVICE_HELP
from myrmb_data.errors import MyRMBError, Terminated
from myrmb_data.iqa.registry import METHODS
from myrmb_data.presets import PRESETS
from myrmb_data.store import COMPRESSIONS, SPLITS
from myrmb_data.tasks import TASKS

app = typer.Typer(
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="MyRMB: image quality via robotic manipulation behaviours.",
)

# Choices come from their owners, so that --help lists them and a typo is refused before any work.
Task = Literal[tuple(TASKS)]  # type: ignore[valid-type]
TaskOrBoth = Literal[(*TASKS, "both")]  # type: ignore[valid-type]
Split = Literal[(*SPLITS, "all")]  # type: ignore[valid-type]
BuildPreset = Literal[tuple(PRESETS)]  # type: ignore[valid-type]
TrainPreset = Literal["paper", "cpu", "tiny"]
Compression = Literal[tuple(COMPRESSIONS)]  # type: ignore[valid-type]

TaskOpt = typer.Option("high", "--task", help="high (skill selection) or low (routing)")
SeedOpt = typer.Option(0, "--seed", help="dataset seed")
SourceOpt = typer.Option(
    "synthetic", "--source", help="synthetic, luo-raw:PATH, rlds:PATH, or high=SPEC,low=SPEC"
)
TrustOpt = typer.Option(
    False, "--trust-pickle", help="allow pickled source files (luo-raw): they can run code"
)
ForceOpt = typer.Option(False, "--force", help="replace an existing output (kept until the new one is whole)")
WorkersOpt = typer.Option(None, "--workers", min=1, help="processes (default: up to 2)")
METHOD_HELP = f"an IQA method: {', '.join(METHODS)} (`myrmb methods` lists them)"


def _version(value: bool) -> None:
    if value:
        from myrmb_data.versions import version_report

        typer.echo(version_report())
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", is_eager=True, callback=_version, help="toolkit, schema and library versions"
    ),
) -> None:
    """MyRMB: image quality via robotic manipulation behaviours."""


def _workers(n: int | None) -> int:
    import os

    return n if n is not None else min(2, os.cpu_count() or 1)


@app.command()
def references(
    task: Task = TaskOpt,
    count: int = typer.Option(..., "--count", min=1, help="number of reference samples"),
    seed: int = SeedOpt,
    out: Path = typer.Option(..., "--out", help="HDF5 file to write"),
    source: str = SourceOpt,
    trust_pickle: bool = TrustOpt,
    force: bool = ForceOpt,
    workers: int = WorkersOpt,
) -> None:
    """Write COUNT clean reference samples of TASK to an HDF5 file."""
    from myrmb_data.fileio import check_writable
    from myrmb_data.progress import StageTimer
    from myrmb_data.sources import get_source
    from myrmb_data.store import write_references
    from myrmb_data.tasks import task_spec

    spec = task_spec(task)
    check_writable(out, force)
    src = get_source(source, trust_pickle)
    timer = StageTimer()
    with timer.stage(f"render {task}", count) as step:
        batch = src.references(spec.name, range(count), seed, workers=_workers(workers), progress=step)
    with timer.stage("write"):
        write_references(out, batch, {"source": src.describe(), "seed": seed, "count": count}, force=force)
    typer.echo(f"wrote {count} {task}-level references to {out}")
    typer.echo(timer.summary())


@app.command()
def preview(
    task: Task = TaskOpt,
    out: Path = typer.Option(..., "--out", help="PNG file to write"),
    count: int = typer.Option(8, "--count", min=1, help="samples to show"),
    seed: int = SeedOpt,
    source: str = SourceOpt,
    trust_pickle: bool = TrustOpt,
    force: bool = ForceOpt,
) -> None:
    """Draw a contact sheet of random reference samples with their labels."""
    from myrmb_data.fileio import check_writable
    from myrmb_data.preview import contact_sheet, write_png
    from myrmb_data.sources import get_source
    from myrmb_data.tasks import task_spec

    spec = task_spec(task)
    check_writable(out, force)
    batch = get_source(source, trust_pickle).references(spec.name, range(count), seed, stream="preview")
    write_png(out, contact_sheet(batch, list(range(count))), force)
    typer.echo(f"wrote {out}")


@app.command("show-distortions")
def show_distortions(
    out: Path = typer.Option(..., "--out", help="PNG file to write"),
    task: Task = TaskOpt,
    seed: int = SeedOpt,
    view: str = typer.Option(None, "--view", help="camera view (default: the task's first)"),
    index: int = typer.Option(0, "--index", min=0, help="which reference sample"),
    source: str = SourceOpt,
    trust_pickle: bool = TrustOpt,
    force: bool = ForceOpt,
) -> None:
    """Draw every distortion type (rows) at every level (columns) on one reference view."""
    from myrmb_data.fileio import check_writable
    from myrmb_data.preview import distortion_sheet, write_png
    from myrmb_data.sources import get_source
    from myrmb_data.tasks import task_spec

    spec = task_spec(task)
    view = view or spec.views[0]
    if view not in spec.views:
        raise MyRMBError(f"task {task!r} has no view {view!r}; its views: {', '.join(spec.views)}")
    if index < 0:
        raise MyRMBError(f"--index must be >= 0, got {index}")
    check_writable(out, force)
    batch = get_source(source, trust_pickle).references(spec.name, [index], seed)
    image = batch.arrays[f"images/{view}"][0]
    write_png(out, distortion_sheet(image, seed, (spec.name, index, view)), force)
    typer.echo(f"wrote {out}")


@app.command("source-report")
def source_report(
    count: int = typer.Option(4000, "--count", min=1, help="samples per task"),
    seed: int = SeedOpt,
    source: str = SourceOpt,
    trust_pickle: bool = TrustOpt,
    as_json: bool = typer.Option(False, "--json", help="print JSON"),
) -> None:
    """How far the labels can be guessed without images: skill balance, majority baseline, z-only R^2."""
    from myrmb_data.sources import get_source
    from myrmb_data.sources.report import report

    src = get_source(source, trust_pickle)
    kw = {"render_images": False} if src.name == "synthetic" else {}
    high = src.references("high", range(count), seed, **kw).arrays
    low = src.references("low", range(count), seed, **kw).arrays
    rep = report(high, low)
    if as_json:
        typer.echo(json.dumps(rep, indent=2))
        return
    h, lo = rep["high"], rep["low"]
    typer.echo(f"high-level, {h['n']} samples")
    for name, share in h["skill_distribution"].items():
        typer.echo(f"  {name:<8} {100 * share:5.1f} %")
    typer.echo(
        f"  majority skill per (history, binned z), held-out accuracy: "
        f"{100 * h['majority_baseline_accuracy']:.1f} %"
    )
    typer.echo(f"low-level, {lo['n']} samples: held-out R^2 of each action component from z alone")
    for name, r2 in lo["z_r2"].items():
        typer.echo(f"  {name:<3} {r2:+.3f}")


@app.command("build-dataset")
def build_dataset_cmd(
    out: Path = typer.Option(Path("myrmb.h5"), "--out", help="HDF5 file to write"),
    source: str = SourceOpt,
    trust_pickle: bool = TrustOpt,
    preset: BuildPreset = typer.Option("paper", "--preset", help="paper: 56,992 samples; tiny: 520"),
    seed: int = SeedOpt,
    policy_high: Path = typer.Option(None, "--policy-high", help="high-level reference policy checkpoint"),
    policy_low: Path = typer.Option(None, "--policy-low", help="low-level reference policy checkpoint"),
    precision: Literal["fp32", "bf16"] = typer.Option(
        "fp32", "--precision", help="label embedding precision"
    ),
    compression: Compression = typer.Option("none", "--compression", help="image compression"),
    label_threads: int = typer.Option(2, "--label-threads", help="torch threads of the label embeddings"),
    force: bool = ForceOpt,
    workers: int = typer.Option(None, "--workers", min=1, help="processes (default: up to 2); Dask workers"),
    shard: str = typer.Option(None, "--shard", help="build only shard I/N (1-based) into --out"),
    executor: Literal["local", "dask"] = typer.Option(
        "local", "--executor", help="dask: shards as Dask tasks"
    ),
    shards: int = typer.Option(None, "--shards", help="with --executor dask: shard count (2 per worker)"),
    scheduler: str = typer.Option(None, "--scheduler", help="with --executor dask: a scheduler address"),
    shard_dir: Path = typer.Option(None, "--shard-dir", help="shared folder for shards (<out>.shards)"),
) -> None:
    """Build the MyRMB dataset: references, distortions, frozen-policy labels, into one HDF5 file."""
    from myrmb_data.build import BuildConfig, build_dataset
    from myrmb_data.fileio import check_writable
    from myrmb_data.presets import get_preset
    from myrmb_data.progress import StageTimer

    cfg = BuildConfig(source, get_preset(preset), seed, precision, compression, label_threads, trust_pickle)
    check_writable(out, force)
    timer = StageTimer()
    given = {"high": policy_high, "low": policy_low}
    if executor not in ("local", "dask"):
        raise MyRMBError(f"unknown executor {executor!r}; valid: local, dask")
    if executor == "dask":
        if shard is not None:
            raise MyRMBError("--shard builds one shard by hand; --executor dask builds them all")
        from myrmb_data.distributed import build_with_dask

        summary = build_with_dask(
            out, cfg, given, shards, _workers(workers), scheduler, shard_dir, force, timer, typer.echo
        )
    else:
        summary = build_dataset(
            out,
            cfg,
            given,
            force=force,
            workers=_workers(workers),
            timer=timer,
            log=typer.echo,
            shard=_parse_shard(shard) if shard else None,
        )
    what = f"shard {shard} " if shard else ""
    typer.echo(
        f"wrote {what}{out}: {sum(summary['counts'].values())} samples, "
        f"digest {summary['content_digest'][:16]}"
    )
    typer.echo(timer.summary())


def _parse_shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise MyRMBError(f"--shard must be I/N (e.g. 1/4), got {text!r}") from None
    if n < 1 or not 1 <= i <= n:
        raise MyRMBError(f"--shard {text}: need 1 <= I <= N")
    return i, n


@app.command("merge")
def merge_cmd(
    shards: list[Path] = typer.Argument(..., help="the shard files of one build, in any order"),
    out: Path = typer.Option(..., "--out", help="dataset file to write"),
    force: bool = ForceOpt,
) -> None:
    """Merge the shards of a build into the dataset a single machine would have written."""
    from myrmb_data.progress import StageTimer
    from myrmb_data.shards import merge

    timer = StageTimer()
    summary = merge(shards, out, force, timer)
    typer.echo(
        f"wrote {out} from {summary['shards']} shards: {sum(summary['counts'].values())} samples, "
        f"digest {summary['content_digest'][:16]}"
    )
    typer.echo(timer.summary())


@app.command("train-reference-policy")
def train_reference_policy_cmd(
    task: Task = TaskOpt,
    out: Path = typer.Option(..., "--out", help="checkpoint file to write"),
    source: str = SourceOpt,
    trust_pickle: bool = TrustOpt,
    preset: BuildPreset = typer.Option("paper", "--preset", help="whose training settings to use"),
    seed: int = SeedOpt,
    force: bool = ForceOpt,
    workers: int = WorkersOpt,
) -> None:
    """Train a frozen reference policy (Luo et al.'s architecture) on clean data."""
    from myrmb_data.fileio import check_writable
    from myrmb_data.presets import get_preset
    from myrmb_data.progress import StageTimer
    from myrmb_data.reference_policy import save_checkpoint, train_reference_policy
    from myrmb_data.sources import get_source
    from myrmb_data.tasks import task_spec

    spec = task_spec(task)
    check_writable(out, force)
    train = get_preset(preset).policy(spec.name)
    timer = StageTimer()
    with timer.stage(f"train policy {task}", train.steps) as step:
        policy, info = train_reference_policy(
            spec.name, get_source(source, trust_pickle), seed, train, workers=_workers(workers), progress=step
        )
    sha = save_checkpoint(out, policy, info, force=True)
    typer.echo(f"wrote {out} (sha256 {sha}); held-out {info['metrics']}")
    typer.echo(timer.summary())


@app.command()
def info(
    file: Path = typer.Argument(..., help="a MyRMB dataset file"),
    as_json: bool = typer.Option(False, "--json", help="print JSON"),
) -> None:
    """Counts per task, split, type and level; versions; checkpoints; the content digest."""
    from myrmb_data.stats import dataset_info

    rep = dataset_info(file)
    if as_json:
        typer.echo(json.dumps(rep, indent=2))
        return
    typer.echo(
        f"{file}: schema {rep['schema_version']}, toolkit {rep['toolkit_version']}, "
        f"source {rep['source'].get('source')}, preset {rep['preset']}, seed {rep['seed']}"
    )
    typer.echo(f"content digest {rep['content_digest']}")
    for task, t in rep["tasks"].items():
        typer.echo(
            f"{task}: {t['samples']} samples ({t['references']} references); splits "
            + ", ".join(f"{k} {v}" for k, v in t["splits"].items())
        )
        typer.echo("  " + ", ".join(f"{k} {v}" for k, v in t["types"].items()))
        typer.echo(f"  policy sha256 {t['policy_sha256']}, held-out {t['policy_metrics']}")


@app.command()
def validate(file: Path = typer.Argument(..., help="a MyRMB dataset file")) -> None:
    """Check schema, counts, ranges, NaN, split disjointness and the content digest."""
    from myrmb_data.progress import StageTimer
    from myrmb_data.store import validate as check

    rep = check(file, stage=StageTimer().stage)
    typer.echo(
        f"{file}: valid ({', '.join(f'{k} {v}' for k, v in rep['tasks'].items())} rows; "
        f"digest {rep['content_digest'][:16]})"
    )


@app.command("export")
def export_cmd(
    file: Path = typer.Argument(..., help="a MyRMB dataset file"),
    fmt: Literal["hf", "iqa-folder"] = typer.Option(
        ..., "--format", help="hf: Parquet for Hugging Face datasets; iqa-folder: PNGs + meta_info.csv"
    ),
    out: Path = typer.Option(..., "--out", help="folder to write"),
    force: bool = ForceOpt,
) -> None:
    """Export a build for Hugging Face `datasets` or as a KADID/pyiqa-style image folder."""
    from myrmb_data.exports import export
    from myrmb_data.progress import StageTimer
    from myrmb_data.store import KIND_DATASET, open_file

    with open_file(file, KIND_DATASET) as f:
        total = sum(len(f[t]["level"]) for t in TASKS)
    timer = StageTimer()
    with timer.stage(f"export {fmt}", total) as step:
        counts = export(file, fmt, out, force, progress=step)
    rows = ", ".join(f"{t} " + "/".join(str(n) for n in c.values()) for t, c in counts.items())
    typer.echo(f"wrote {out} ({fmt}; rows train/val/test: {rows})")
    typer.echo(timer.summary())


@app.command()
def stats(
    file: Path = typer.Argument(..., help="a MyRMB dataset file"),
    out: Path = typer.Option(Path("stats"), "--out", help="folder for the PNG and CSV files"),
    force: bool = ForceOpt,
) -> None:
    """The paper's dataset statistics: frozen-policy accuracy / MAE and mean ED per type and level."""
    from myrmb_data.stats import write_stats

    rep = write_stats(file, out, force)
    for task, r in rep.items():
        harm = "accuracy drop" if task == "high" else "MAE rise"
        mono = ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in r["ed_rises_with_level"].items())
        typer.echo(
            f"{task}: reference {r['metric']} {r['reference']:.4f}; Spearman(mean ED, {harm}) over the "
            f"25 cells = {r['spearman_ed_vs_harm']:.3f}; ED rises with level: {mono}"
        )
    typer.echo(f"wrote figures and tables to {out}")


@app.command("eval-iqa")
def eval_iqa(
    method: str = typer.Option(None, "--method", help=METHOD_HELP),
    predictions: Path = typer.Option(None, "--predictions", help="CSV sample_id,score of an external method"),
    lower_is_better: bool = typer.Option(
        False, "--lower-is-better", help="with --predictions: lower = better"
    ),
    dataset: Path = typer.Option(Path("myrmb.h5"), "--dataset", help="a MyRMB dataset file"),
    task: TaskOrBoth = typer.Option("both", "--task", help="the task(s) to score"),
    split: Split = typer.Option("test", "--split", help="the split to score"),
    net: str = typer.Option("alex", "--net", help="LPIPS backbone: alex, vgg or squeeze"),
    view_pool: str = typer.Option("mean", "--view-pool", help="pool the views' scores: mean or min"),
    fit: str = typer.Option("none", "--fit", help="none or logistic4 (before PLCC and RMSE)"),
    n_boot: int = typer.Option(
        1000, "--bootstrap", min=0, help="bootstrap resamples over references (0: none)"
    ),
    include_references: bool = typer.Option(False, "--include-references", help="score the references too"),
    weights_dir: Path = typer.Option(None, "--weights-dir", help="extra folder to look for weight files in"),
    checkpoint: list[Path] = typer.Option(
        None, "--checkpoint", help="with --method learned: an IQA checkpoint (once per task)"
    ),
    device: str = typer.Option("auto", "--device", help=DEVICE_HELP),
    as_json: bool = typer.Option(False, "--json", help="print the result as JSON"),
    out: Path = typer.Option(None, "--out", help="write the result JSON here"),
    force: bool = ForceOpt,
) -> None:
    """Score an IQA method against MyRMB's quality labels: PLCC, SRCC, KRCC, RMSE, per type, intervals."""
    from myrmb_data.devices import resolve_device
    from myrmb_data.fileio import atomic_target, check_writable
    from myrmb_data.iqa.evaluate import evaluate, tasks_to_score
    from myrmb_data.iqa.registry import MethodOptions
    from myrmb_data.progress import StageTimer

    inputs = [dataset, predictions, *(checkpoint or [])]
    if out is not None:
        check_writable(out, force, inputs)
    opts = MethodOptions(resolve_device(device), weights_dir, net)
    plan = tasks_to_score(task, method, _checkpoints_by_task(checkpoint or []))
    timer = StageTimer()
    results = [
        evaluate(
            dataset,
            t,
            method=method,
            predictions=predictions,
            split=None if split == "all" else split,
            opts=dataclasses.replace(opts, checkpoint=ckpt),
            include_references=include_references,
            view_pool=view_pool,
            fit=fit,
            n_boot=n_boot,
            higher_is_better=not lower_is_better,
            stage=timer.stage,
        )
        for t, ckpt in plan
    ]
    payload = results[0] if len(results) == 1 else results
    if out is not None:
        with atomic_target(out, force, inputs) as tmp:
            tmp.write_text(json.dumps(payload, indent=2, allow_nan=False) + "\n")
    if as_json:
        typer.echo(json.dumps(payload, indent=2))
        return
    for r in results:
        typer.echo(format_result(r))
    if out is not None:
        typer.echo(f"wrote {out}")


@app.command("train-iqa")
def train_iqa_cmd(
    task: Task = TaskOpt,
    dataset: Path = typer.Option(Path("myrmb.h5"), "--dataset", help="a MyRMB dataset file"),
    out: Path = typer.Option(..., "--out", help="checkpoint to write (best validation loss)"),
    model: Literal["mviqa", "clipiqa+"] = typer.Option(
        "mviqa", "--model", help="mviqa (the paper's model) or clipiqa+ (fine-tune)"
    ),
    multimodal: bool = typer.Option(False, "--multimodal", help="also feed z (and the skill history)"),
    preset: TrainPreset = typer.Option("cpu", "--preset", help="cpu: < 20 min on 2 cores"),
    seed: int = SeedOpt,
    resume: bool = typer.Option(False, "--resume", help="continue an interrupted run from <stem>.last.pt"),
    force: bool = typer.Option(False, "--force", help="overwrite --out and start over"),
    weights_dir: Path = typer.Option(None, "--weights-dir", help="where the CLIP weights are (clipiqa+)"),
) -> None:
    """Train the learned IQA model on the train split; keep the best-validation checkpoint."""
    import math

    from myrmb_data.iqa.learned import IQAConfig
    from myrmb_data.iqa.train import side_files, train_iqa
    from myrmb_data.presets import get_iqa_preset
    from myrmb_data.progress import StageTimer
    from myrmb_data.tasks import task_spec

    cfg = IQAConfig(task_spec(task).name, model, multimodal)
    tr = get_iqa_preset(preset, cfg.task)
    timer = StageTimer()
    steps = None
    if tr.samples_per_epoch:
        steps = tr.epochs * math.ceil(tr.samples_per_epoch / tr.batch)
    with timer.stage(f"train-iqa {task}", steps) as step:
        info = train_iqa(
            dataset, cfg, tr, out, seed, preset, resume, force, weights_dir, progress=step, log=typer.echo
        )
    typer.echo(
        f"wrote {out}: best val loss {info['best_val_loss']:.5f} at epoch {info['best_epoch']}; "
        f"log {side_files(out)[1]}"
    )
    typer.echo(timer.summary())


@app.command("predict-iqa")
def predict_iqa_cmd(
    checkpoint: Path = typer.Argument(..., help="an IQA checkpoint from `myrmb train-iqa`"),
    dataset: Path = typer.Option(Path("myrmb.h5"), "--dataset", help="a MyRMB dataset file"),
    split: Split = typer.Option("test", "--split", help="the split to score"),
    out: Path = typer.Option(..., "--out", help="CSV to write: sample_id,score"),
    include_references: bool = typer.Option(False, "--include-references", help="score the references too"),
    weights_dir: Path = typer.Option(None, "--weights-dir", help="where the CLIP weights are (clipiqa+)"),
    force: bool = ForceOpt,
) -> None:
    """Predict the quality of every sample of a split (a predictions file for eval-iqa and submit)."""
    import pandas as pd

    from myrmb_data.fileio import atomic_target, check_writable
    from myrmb_data.iqa.evaluate import select_rows
    from myrmb_data.iqa.learned import IQAConfig, load_iqa, predict_rows
    from myrmb_data.progress import StageTimer
    from myrmb_data.store import KIND_DATASET, open_file

    check_writable(out, force, [dataset, checkpoint])
    model, info, _ = load_iqa(checkpoint, weights_dir=weights_dir)
    cfg = IQAConfig(**info["config"])
    with open_file(dataset, KIND_DATASET) as f:
        rows = select_rows(f, cfg.task, None if split == "all" else split, include_references)
    timer = StageTimer()
    with timer.stage(f"predict {cfg.task}", len(rows.index)) as step:
        scores = predict_rows(model, cfg, dataset, rows.index, progress=step)
    with atomic_target(out, force, [dataset, checkpoint]) as tmp:
        pd.DataFrame({"sample_id": rows.sample_id, "score": scores}).to_csv(
            tmp, index=False, float_format="%.8g"
        )
    typer.echo(f"wrote {len(scores)} {cfg.task}-level predictions to {out}")


@app.command("gradient-maps")
def gradient_maps_cmd(
    checkpoint: Path = typer.Argument(..., help="an IQA checkpoint from `myrmb train-iqa`"),
    dataset: Path = typer.Option(Path("myrmb.h5"), "--dataset", help="a MyRMB dataset file"),
    out: Path = typer.Option(Path("gradient_maps"), "--out", help="folder for the PNG files"),
    ref: int = typer.Option(None, "--ref", help="reference index (default: the first of --split)"),
    level: int = typer.Option(3, "--level", min=1, max=5, help="distortion level shown"),
    split: Split = typer.Option("test", "--split", help="split to take the default reference from"),
    weights_dir: Path = typer.Option(None, "--weights-dir", help="where the CLIP weights are (clipiqa+)"),
    force: bool = ForceOpt,
) -> None:
    """Input-gradient saliency of the predicted score on every view, one reference, each distortion type."""
    from myrmb_data.iqa.saliency import gradient_maps

    paths = gradient_maps(checkpoint, dataset, out, ref, level, split, weights_dir, force=force)
    typer.echo(f"wrote {len(paths)} PNG files to {out} ({paths[-1].name} shows them all)")


def _checkpoints_by_task(paths: list[Path]) -> dict[str, Path]:
    from myrmb_data.iqa.learned import read_iqa_checkpoint

    out: dict[str, Path] = {}
    for p in paths:
        t = read_iqa_checkpoint(p)[0]["config"]["task"]
        if t in out:
            raise MyRMBError(f"{p}: a second {t}-level checkpoint (the first: {out[t]})")
        out[t] = p
    return out


def format_result(r: dict) -> str:
    c, ci = r["criteria"], r.get("intervals", {})

    def cell(k: str) -> str:
        return f"{c[k]:.4f}" + (f" [{ci[k][0]:.3f}, {ci[k][1]:.3f}]" if k in ci else "")

    head = f"{r['method']} {r['task']} ({r['split']}, n={r['n']})"
    return f"{head}: PLCC {cell('plcc')}  SRCC {cell('srcc')}  KRCC {cell('krcc')}  RMSE {cell('rmse')}"


@app.command()
def report(
    results: list[Path] = typer.Argument(..., help="result JSON files of eval-iqa"),
    out: Path = typer.Option(
        Path("iqa_table.md"), "--out", help="Markdown table (a .csv is written beside it)"
    ),
    force: bool = ForceOpt,
) -> None:
    """Gather eval-iqa result files into the paper's IQA table (Markdown and CSV)."""
    from myrmb_data.iqa.report import write_report

    md = write_report(results, out, force)
    typer.echo(md)


weights_app = typer.Typer(help="Pretrained weight files of the deep IQA methods.", no_args_is_help=True)
app.add_typer(weights_app, name="weights")


@weights_app.command("status")
def weights_status(
    weights_dir: Path = typer.Option(None, "--weights-dir", help="extra folder to look in"),
) -> None:
    """Per method: the files it needs, their canonical names and checksums, and where they are looked for."""
    from myrmb_data.iqa.registry import describe_methods

    for m in describe_methods(weights_dir):
        typer.echo(_method_line(m))
        for w in m["weights"]:
            typer.echo(
                f"    {w['file']}  sha256 {w['sha256'] or '(none published)'}  {w['state']}  {w['path']}\n"
                f"      from {w['url']}"
            )


def _method_line(m: dict) -> str:
    kind = {"fr": "full-reference", "nr": "no-reference"}.get(m["kind"], m["kind"])
    better = {True: "higher is better", False: "lower is better", None: "direction per metric"}[
        m["higher_is_better"]
    ]
    if not m["extra_installed"]:
        state = f"needs pip install 'myrmb[{m['extra']}]'"
    elif m["weights_fetched_by"]:
        state = f"weights (if any) fetched by {m['weights_fetched_by']}"
    elif not m["weights"]:
        state = "no weights needed"
    else:
        state = "ready" if m["ready"] else "weights missing"
    return f"{m['name']:<9} {kind}, {better}, {state}"


@app.command()
def methods(
    weights_dir: Path = typer.Option(None, "--weights-dir", help="extra folder to look for weight files in"),
    as_json: bool = typer.Option(False, "--json", help="print JSON"),
) -> None:
    """Every IQA method: full- or no-reference, which way is better, weights needed, and whether it runs."""
    from myrmb_data.iqa.registry import describe_methods

    rows = describe_methods(weights_dir)
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    for m in rows:
        typer.echo(f"{_method_line(m)}  ({m['description']})")


@weights_app.command("import")
def weights_import(
    paths: list[Path] = typer.Argument(..., help="weight files downloaded elsewhere"),
    weights_dir: Path = typer.Option(None, "--weights-dir", help="install here instead of the caches"),
) -> None:
    """Verify weight files and install them under their canonical names where the methods look."""
    from myrmb_data.iqa.weights import import_files

    for src, dest in import_files(paths, weights_dir):
        typer.echo(f"installed {src} -> {dest}")


@app.command("train-policy")
def train_policy_cmd(
    task: Task = TaskOpt,
    variant: Literal["baseline", "quality", "confidence"] = typer.Option(
        "confidence", "--variant", help="the framework's variant"
    ),
    quality_embedding: bool = typer.Option(
        False, "--quality-embedding", help="concatenate the IQA model's embedding into the decision model"
    ),
    iqa: Path = typer.Option(None, "--iqa", help="IQA checkpoint of this task (`myrmb train-iqa`)"),
    dataset: Path = typer.Option(Path("myrmb.h5"), "--dataset", help="a MyRMB dataset file"),
    preset: TrainPreset = typer.Option("cpu", "--preset", help="training settings"),
    seed: int = SeedOpt,
    out: Path = typer.Option(..., "--out", help="checkpoint to write (best validation NLL)"),
    force: bool = ForceOpt,
) -> None:
    """Train a decision model with the confidence-based framework (or its baseline variants)."""
    import math

    from myrmb_data.confidence import DecisionConfig, IQAFeatures, save_decision, train_decision
    from myrmb_data.fileio import check_writable
    from myrmb_data.presets import get_decision_preset
    from myrmb_data.progress import StageTimer
    from myrmb_data.store import dataset_digest
    from myrmb_data.tasks import task_spec

    cfg = DecisionConfig(task_spec(task).name, variant, quality_embedding)
    tr = get_decision_preset(preset, cfg.task)
    check_writable(out, force)
    digest = dataset_digest(dataset)
    features = IQAFeatures(iqa, dataset, cfg.task) if iqa is not None else None
    timer = StageTimer()
    steps = tr.epochs * math.ceil(tr.samples_per_epoch / tr.batch) if tr.samples_per_epoch else None
    with timer.stage(f"train-policy {task} {variant}", steps) as step:
        res = train_decision(dataset, cfg, tr, seed, features, progress=step, log=typer.echo)
    save_decision(out, res, digest)
    typer.echo(f"wrote {out}: test {res['test']} (best val NLL {res['best_val_nll']:.4f})")
    typer.echo(timer.summary())


experiment_app = typer.Typer(help="The paper's experiments, reproduced on a build.", no_args_is_help=True)
app.add_typer(experiment_app, name="experiment")


@experiment_app.command("decision")
def experiment_decision(
    dataset: Path = typer.Option(Path("myrmb.h5"), "--dataset", help="a MyRMB dataset file"),
    iqa: list[Path] = typer.Option(..., "--iqa", help="IQA checkpoint, once per task to run"),
    preset: TrainPreset = typer.Option("cpu", "--preset", help="cpu: < 60 min on 2 cores"),
    seeds: int = typer.Option(3, "--seeds", min=1, help="seeds per variant"),
    out: Path = typer.Option(Path("decision"), "--out", help="folder for the tables and the figure"),
    force: bool = ForceOpt,
) -> None:
    """Train every variant with the same seeds; write the decision tables and the quality-group figure."""
    from myrmb_data.experiment import run_experiment, runs_plan
    from myrmb_data.progress import StageTimer

    by_task = _checkpoints_by_task(iqa)
    timer = StageTimer()
    with timer.stage("decision experiment", len(runs_plan(list(by_task))) * seeds) as step:
        run_experiment(dataset, by_task, out, preset, seeds, log=typer.echo, progress=step, force=force)
    typer.echo((out / "decision_table.md").read_text())
    typer.echo(f"wrote {out}/: decision_table, quality_embedding, quality_groups (.md/.csv/.png), runs.csv")
    typer.echo(timer.summary())


BoardOpt = typer.Option(Path("leaderboard"), "--board", help="the leaderboard folder")


@app.command()
def submit(
    predictions: Path = typer.Argument(..., help="CSV sample_id,score over the test split of one task"),
    meta: Path = typer.Option(..., "--meta", help="metadata JSON (see `myrmb leaderboard template`)"),
    dataset: Path = typer.Option(Path("myrmb.h5"), "--dataset", help="the build the scores were made on"),
    board: Path = BoardOpt,
    replace: bool = typer.Option(False, "--replace", help="replace a submission of the same name and task"),
) -> None:
    """Validate and score a leaderboard submission, store it, and re-render the board."""
    from myrmb_data.leaderboard import submit as do_submit

    path = do_submit(predictions, meta, dataset, board, replace)
    rec = json.loads(path.read_text())
    typer.echo(format_result({**rec["result"], "method": rec["meta"]["method"], "task": rec["meta"]["task"]}))
    typer.echo(f"stored {path}; rendered {board / 'README.md'}, index.html and leaderboard.json")


board_app = typer.Typer(help="The leaderboard: render it, check it against its data.", no_args_is_help=True)
app.add_typer(board_app, name="leaderboard")


@board_app.command("render")
def board_render(board: Path = BoardOpt) -> None:
    """Rewrite README.md and index.html of the board from its stored submissions."""
    from myrmb_data.leaderboard import render

    md, page, js = render(board)
    typer.echo(f"wrote {md}, {page} and {js}")


@board_app.command("check")
def board_check(
    dataset: Path = typer.Option(Path("myrmb.h5"), "--dataset", help="the build the board was scored on"),
    board: Path = BoardOpt,
) -> None:
    """Rescore every stored submission; fail if any stored number differs."""
    from myrmb_data.leaderboard import check, load_submissions

    problems = check(board, dataset)
    if problems:
        raise MyRMBError(f"{len(problems)} problem(s): " + "; ".join(problems))
    typer.echo(f"{board}: all {len(load_submissions(board))} submissions rescore identically on {dataset}")


@board_app.command("template")
def board_template(
    dataset: Path = typer.Option(Path("myrmb.h5"), "--dataset", help="the build you scored"),
    task: Task = TaskOpt,
) -> None:
    """Print a metadata JSON to fill in, with the build's digest and the task set."""
    from myrmb_data.store import dataset_digest
    from myrmb_data.tasks import task_spec

    digest = dataset_digest(dataset)
    meta = {
        "method": "My method",
        "authors": ["A. Author"],
        "paper": "",
        "code": "",
        "task": task_spec(task).name,
        "reference": "no",
        "higher_is_better": True,
        "dataset_digest": digest,
        "split": "test",
        "training_data": "none",
        "architecture": "",
        "venue": "",
        "notes": "",
    }
    typer.echo(json.dumps(meta, indent=2))


@app.command()
def card(check: bool = typer.Option(False, "--check", help="fail if DATASET_CARD.md is out of date")) -> None:
    """Rewrite the generated tables of DATASET_CARD.md from the code."""
    from myrmb_data.card import CARD, update

    current = update(CARD, check=check)
    if check and not current:
        raise MyRMBError(f"{CARD}: generated blocks are out of date; run `myrmb card`")
    typer.echo(f"{CARD}: {'up to date' if current else 'updated'}")


def _exception_types(name: str) -> tuple[type[BaseException], ...]:
    """``name`` from every Click the installed Typer may raise: its bundled copy (Typer >= 0.26), its own
    exceptions, and the separate ``click`` package (older Typer)."""
    found = []
    for module in ("typer.exceptions", "typer._click.exceptions", "click.exceptions"):
        try:
            cls = getattr(importlib.import_module(module), name, None)
        except ImportError:
            continue
        if isinstance(cls, type) and issubclass(cls, BaseException) and cls not in found:
            found.append(cls)
    return tuple(found)


def _on_sigterm(signum: int, frame: object) -> None:
    raise Terminated()


def run(argv: list[str] | None = None) -> int:
    """Run the command line; return the exit status. User errors and bad usage are one line on stderr
    and status 2; Ctrl-C is status 130, SIGTERM 143, both after every partial file is removed."""
    try:
        rv = app(args=argv, prog_name="myrmb", standalone_mode=False)
    except MyRMBError as exc:
        return _fail(str(exc))
    except Terminated:
        print("myrmb: terminated", file=sys.stderr)
        return 143
    except (KeyboardInterrupt, *_exception_types("Abort")):
        rv = 130
    except _exception_types("ClickException") as exc:
        if type(exc).__name__ == "NoArgsIsHelpError":  # bare `myrmb` or a bare command group
            text = exc.format_message().strip()  # rich help is printed by Typer itself, plain help is not
            if text:
                print(text, file=sys.stderr)
            return 2
        ctx = getattr(exc, "ctx", None)
        hint = f" (see `{ctx.command_path} --help`)" if ctx is not None else ""
        return _fail(exc.format_message() + hint)
    except _exception_types("Exit") as exc:
        rv = exc.exit_code
    if rv == 130:  # Typer turns KeyboardInterrupt into Exit(130)
        print("myrmb: interrupted", file=sys.stderr)
    return rv if isinstance(rv, int) else 0


def _fail(message: str) -> int:
    print(f"myrmb: error: {' '.join(message.split())}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``myrmb`` executable."""
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        code = run(argv)
    finally:
        signal.signal(signal.SIGTERM, previous)
    sys.exit(code)


if __name__ == "__main__":
    main()
