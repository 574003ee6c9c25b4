"""Commands that make and inspect data: references, previews, builds, shards, info, exports, stats."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from myrmb_data.build.config import BuildConfig
from myrmb_data.build.execution import Execution
from myrmb_data.cli import options as o
from myrmb_data.cli.app import app
from myrmb_data.cli.configs import from_config
from myrmb_data.core.errors import MyRMBError


@app.command()
def references(
    task: o.Task = o.TaskOpt,
    count: int = typer.Option(..., "--count", min=1, help="number of reference samples"),
    seed: int = o.SeedOpt,
    out: Path = typer.Option(..., "--out", help="HDF5 file to write"),
    source: str = o.SourceOpt,
    trust_pickle: bool = o.TrustOpt,
    force: bool = o.ForceOpt,
    workers: int = o.WorkersOpt,
) -> None:
    """Write COUNT clean reference samples of TASK to an HDF5 file."""
    from myrmb_data.core.progress import StageTimer
    from myrmb_data.sources import get_source
    from myrmb_data.store.references import write_reference_file

    timer = StageTimer()
    src = get_source(source, trust_pickle)
    write_reference_file(
        src, task, count, out, seed=seed, workers=o.workers(workers), force=force, timer=timer
    )
    typer.echo(f"wrote {count} {task}-level references to {out}")
    typer.echo(timer.summary())


@app.command()
def preview(
    task: o.Task = o.TaskOpt,
    out: Path = typer.Option(..., "--out", help="PNG file to write"),
    count: int = typer.Option(8, "--count", min=1, max=64, help="samples to show"),
    seed: int = o.SeedOpt,
    source: str = o.SourceOpt,
    trust_pickle: bool = o.TrustOpt,
    force: bool = o.ForceOpt,
) -> None:
    """Draw a contact sheet of random reference samples with their labels."""
    from myrmb_data.sources import get_source
    from myrmb_data.sources.preview import preview_sheet

    preview_sheet(get_source(source, trust_pickle), task, out, count=count, seed=seed, force=force)
    typer.echo(f"wrote {out}")


@app.command("show-distortions")
def show_distortions(
    out: Path = typer.Option(..., "--out", help="PNG file to write"),
    task: o.Task = o.TaskOpt,
    seed: int = o.SeedOpt,
    view: str = typer.Option(None, "--view", help="camera view (default: the task's first)"),
    index: int = typer.Option(0, "--index", min=0, help="which reference sample"),
    source: str = o.SourceOpt,
    trust_pickle: bool = o.TrustOpt,
    force: bool = o.ForceOpt,
) -> None:
    """Draw every distortion type (rows) at every level (columns) on one reference view."""
    from myrmb_data.sources import get_source
    from myrmb_data.sources.preview import distortions_sheet

    src = get_source(source, trust_pickle)
    distortions_sheet(src, task, out, view=view, index=index, seed=seed, force=force)
    typer.echo(f"wrote {out}")


@app.command("source-report")
def source_report(
    count: int = typer.Option(4000, "--count", min=1, help="samples per task"),
    seed: int = o.SeedOpt,
    source: str = o.SourceOpt,
    trust_pickle: bool = o.TrustOpt,
    as_json: bool = o.JsonOpt,
) -> None:
    """How far the labels can be guessed without images: skill balance, majority baseline, z-only R^2."""
    from myrmb_data.core.progress import StageTimer
    from myrmb_data.sources import get_source
    from myrmb_data.sources.report import format_report
    from myrmb_data.sources.report import source_report as make_report

    rep = make_report(get_source(source, trust_pickle), count, seed, stage=StageTimer().stage)
    typer.echo(json.dumps(rep, indent=2) if as_json else "\n".join(format_report(rep)))


@app.command("build-dataset")
@from_config(BuildConfig)
@from_config(Execution, "run")
def build_dataset_cmd(
    out: Path = typer.Option(Path("myrmb.h5"), "--out", help="HDF5 file to write"),
    cfg: BuildConfig = None,
    policy: list[str] = o.PolicyOpt,
    policy_high: list[Path] = o.PolicyHighOpt,
    policy_low: list[Path] = o.PolicyLowOpt,
    force: bool = o.ForceOpt,
    run: Execution = None,
) -> None:
    """Build the MyRMB dataset: references, distortions, frozen-policy labels, into one HDF5 file."""
    from myrmb_data.build.execution import run_build
    from myrmb_data.core.progress import StageTimer

    policies = o.policies(policy, policy_high, policy_low)
    timer = StageTimer()
    summary = run_build(out, cfg, run, policies=policies, force=force, timer=timer, log=typer.echo)
    what = f"shard {run.shard} " if run.shard else ""
    n = sum(summary["counts"].values())
    typer.echo(f"wrote {what}{out}: {n} samples, digest {summary['content_digest'][:16]}")
    typer.echo(timer.summary())


@app.command("merge")
def merge_cmd(
    shards: list[Path] = typer.Argument(..., help="the shard files of one build, in any order"),
    out: Path = typer.Option(..., "--out", help="dataset file to write"),
    force: bool = o.ForceOpt,
) -> None:
    """Merge the shards of a build into the dataset a single machine would have written."""
    from myrmb_data.build.shards import merge
    from myrmb_data.core.progress import StageTimer

    timer = StageTimer()
    summary = merge(shards, out, force=force, timer=timer)
    typer.echo(
        f"wrote {out} from {summary['shards']} shards: {sum(summary['counts'].values())} samples, "
        f"digest {summary['content_digest'][:16]}"
    )
    typer.echo(timer.summary())


@app.command()
def info(file: Path = o.FileArg, as_json: bool = o.JsonOpt) -> None:
    """Counts per task, split, type and level; versions; checkpoints; the content digest."""
    from myrmb_data.stats import dataset_info, format_info

    rep = dataset_info(file)
    typer.echo(json.dumps(rep, indent=2) if as_json else "\n".join(format_info(file, rep)))


@app.command("publish-labels")
def publish_labels(
    file: Path = o.FileArg,
    out: Path = typer.Option(..., "--out", help="folder of published builds to write the record into"),
    description: str = typer.Option(..., "--description", help="what the build is, for validate's line"),
    force: bool = o.ForceOpt,
) -> None:
    """Publish a build's labels: its digests and every label per sample (a few MB), which `validate
    --expect DIGEST` checks a rebuild against without the build itself."""
    from myrmb_data.store.published import publish

    rec = publish(file, out, description, force=force)
    typer.echo(f"wrote the published record of {rec['content_digest'][:16]} to {out}")


@app.command()
def validate(
    file: Path = o.FileArg,
    expect: str = typer.Option(
        None, "--expect", help="the content digest you trust (whole, or its first 16+ hex digits)"
    ),
) -> None:
    """Check schema, counts, ranges, NaN, split disjointness and the content digest, of a build or a
    shard; then say what vouches for the digest: --expect, the build manifest, or a published build."""
    from myrmb_data.core.progress import StageTimer
    from myrmb_data.store import validate as check

    rep = check(file, stage=StageTimer().stage, expect=expect)
    typer.echo(
        f"{file}: valid {rep['kind']} ({', '.join(f'{k} {v}' for k, v in rep['tasks'].items())} rows; "
        f"digest {rep['content_digest'][:16]})"
    )
    typer.echo(
        f"  matches {rep['trusted']}"
        if rep["trusted"]
        else "  nothing vouches for this digest beyond the file itself (whoever edits a file can recompute "
        "its digests): compare it with one you trust, --expect DIGEST"
    )


@app.command("compare")
def compare_cmd(
    a: Path = typer.Argument(..., help="a MyRMB dataset file (e.g. the published build)"),
    b: Path = typer.Argument(..., help="another (e.g. your rebuild)"),
    as_json: bool = o.JsonOpt,
) -> None:
    """Compare two builds: same samples, byte-identical fields, and how close the labels are (largest
    absolute and relative ED and q difference, per-sample Spearman). Exit 1 when the contents differ."""
    from myrmb_data.core.progress import StageTimer
    from myrmb_data.store.compare import compare, format_compare

    rep = compare(a, b, stage=StageTimer().stage)
    typer.echo(json.dumps(rep, indent=2) if as_json else "\n".join(format_compare(rep)))
    if not rep["identical"]:
        raise typer.Exit(1)


@app.command("export")
def export_cmd(
    file: Path = o.FileArg,
    fmt: o.ExportFormat = typer.Option(
        ...,
        "--format",
        help="hf: Parquet and a Hub card for Hugging Face datasets; iqa-folder: a folder of PNGs per task "
        "with pyiqa's FR and NR CSVs and KADID-10k's dmos.csv; lerobot: a LeRobot v3.0 dataset per task",
    ),
    out: Path = typer.Option(..., "--out", help="folder to write"),
    episodes: int = typer.Option(
        None,
        "--episodes",
        min=1,
        help="lerobot: the first N references of each split, each a whole episode (default: all)",
    ),
    trust_pickle: bool = o.TrustOpt,
    force: bool = o.ForceOpt,
) -> None:
    """Export a build for Hugging Face `datasets`, pyiqa / KADID-10k image-folder loaders, or LeRobot."""
    from myrmb_data.core.progress import StageTimer
    from myrmb_data.exports import export

    timer = StageTimer()
    counts = export(
        file, fmt, out, force=force, episodes=episodes, trust_pickle=trust_pickle, stage=timer.stage
    )
    rows = ", ".join(f"{t} " + "/".join(str(n) for n in c.values()) for t, c in counts.items())
    what = "frames" if fmt == "lerobot" else "rows"
    typer.echo(f"wrote {out} ({fmt}; {what} train/val/test: {rows})")
    typer.echo(timer.summary())


@app.command()
def stats(
    file: Path = o.FileArg,
    out: Path = typer.Option(Path("stats"), "--out", help="folder for the PNG and CSV files"),
    force: bool = o.ForceOpt,
) -> None:
    """The paper's dataset statistics: frozen-policy accuracy / MAE and mean ED per type and level."""
    from myrmb_data.stats import format_checks, write_stats

    typer.echo("\n".join(format_checks(write_stats(file, out, force=force))))
    typer.echo(f"wrote figures and tables to {out}")


@app.command()
def card(
    path: Path = typer.Argument(None, help="the card (default: the source checkout's DATASET_CARD.md)"),
    check: bool = typer.Option(False, "--check", help="fail if the card is out of date"),
) -> None:
    """Rewrite the generated tables of DATASET_CARD.md from the code."""
    from myrmb_data.exports.card import checkout_card, update

    path = path or checkout_card()
    current = update(path, check=check)
    if check and not current:
        raise MyRMBError(f"{path}: generated blocks are out of date; run `myrmb card {path}`")
    typer.echo(f"{path}: {'up to date' if current else 'updated'}")


@app.command("judge-agreement")
def judge_agreement(
    file: Path = o.FileArg,
    policy: list[str] = typer.Option(
        None, "--policy", help="TASK=CHECKPOINT, a second judge; repeated per task: an independent panel"
    ),
    policy_high: list[Path] = o.PolicyHighOpt,
    policy_low: list[Path] = o.PolicyLowOpt,
    references: int = typer.Option(200, "--references", min=3, help="references re-labelled per task"),
    seed: int = typer.Option(0, "--seed", min=0, help="which references"),
    out: Path = typer.Option(None, "--out", help="CSV task,sample_id,ed,q: the second judge's labels"),
    device: str = o.DeviceOpt,
    as_json: bool = o.JsonOpt,
    force: bool = o.ForceOpt,
) -> None:
    """Label reliability: a second, independently trained judge (or panel) re-labels a seeded subset of
    references; the Spearman of its label with the build's, per sample and per cell (like inter-rater
    agreement)."""
    from myrmb_data.core.progress import StageTimer
    from myrmb_data.stats.competence import agreement, format_agreement

    policies = o.policies(policy, policy_high, policy_low)
    if not policies:
        raise MyRMBError("give --policy TASK=CHECKPOINT (e.g. from `myrmb train-reference-policy --seed 1`)")
    kw = dict(references=references, seed=seed, device=device, out=out, force=force)
    rep = agreement(file, policies, stage=StageTimer().stage, **kw)
    typer.echo(json.dumps(rep, indent=2) if as_json else "\n".join(format_agreement(rep)))
    if out is not None and not as_json:
        typer.echo(f"wrote {out} (score against it: myrmb eval-iqa --labels {out})")


@app.command("panel-harm")
def panel_harm(
    file: Path = o.FileArg,
    policy: list[str] = typer.Option(
        None, "--policy", help="TASK=CHECKPOINT, repeated in panel order (default: shipped or cached judges)"
    ),
    references: int = typer.Option(
        None, "--references", min=3, help="seeded references per task (default: all)"
    ),
    seed: int = typer.Option(0, "--seed", min=0, help="which references"),
    as_json: bool = o.JsonOpt,
) -> None:
    """Does a panel build's label track the harm to the panel's decisions? Every judge decides every row
    again; the label's criteria against the judges' mean harm, beside judge 0's (the decisions stored)."""
    from myrmb_data.core.progress import StageTimer
    from myrmb_data.stats.panel_harm import format_panel_meaning, panel_meaning

    policies = o.policies(policy, [], [])
    rep = panel_meaning(file, policies, references=references, seed=seed, stage=StageTimer().stage)
    typer.echo(json.dumps(rep, indent=2) if as_json else "\n".join(format_panel_meaning(rep)))
