"""The ``myrmb`` command line. Commands parse, call one function of the package, and print."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import click
import typer

from myrmb_data.errors import MyRMBError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="MyRMB: image quality via robotic manipulation behaviours.",
)

TaskOpt = typer.Option("high", "--task", help="high (skill selection) or low (routing)")
SeedOpt = typer.Option(0, "--seed", help="dataset seed")
SourceOpt = typer.Option("synthetic", "--source", help="reference source: synthetic, or KIND:PATH")


def _workers(n: int | None) -> int:
    return max(1, n if n is not None else min(2, os.cpu_count() or 1))


def _positive(name: str, value: int) -> int:
    if value <= 0:
        raise MyRMBError(f"{name} must be a positive integer, got {value}")
    return value


@app.command()
def references(
    task: str = TaskOpt,
    count: int = typer.Option(..., "--count", help="number of reference samples"),
    seed: int = SeedOpt,
    out: Path = typer.Option(..., "--out", help="HDF5 file to write"),
    source: str = SourceOpt,
    force: bool = typer.Option(False, "--force", help="overwrite an existing --out"),
    workers: int = typer.Option(None, "--workers", help="processes (default: up to 2)"),
) -> None:
    """Write COUNT clean reference samples of TASK to an HDF5 file."""
    from myrmb_data.fileio import check_writable
    from myrmb_data.progress import StageTimer
    from myrmb_data.sources import get_source
    from myrmb_data.store import write_references
    from myrmb_data.tasks import task_spec

    spec = task_spec(task)
    _positive("--count", count)
    check_writable(out, force)
    src = get_source(source)
    timer = StageTimer()
    with timer.stage(f"render {task}", count) as step:
        batch = src.references(spec.name, range(count), seed, workers=_workers(workers), progress=step)
    with timer.stage("write"):
        write_references(out, batch, {"source": src.describe(), "seed": seed, "count": count}, force=force)
    typer.echo(f"wrote {count} {task}-level references to {out}")
    typer.echo(timer.summary())


@app.command()
def preview(
    task: str = TaskOpt,
    out: Path = typer.Option(..., "--out", help="PNG file to write"),
    count: int = typer.Option(8, "--count", help="samples to show"),
    seed: int = SeedOpt,
    source: str = SourceOpt,
) -> None:
    """Draw a contact sheet of random reference samples with their labels."""
    from myrmb_data.fileio import check_writable
    from myrmb_data.preview import contact_sheet, write_png
    from myrmb_data.sources import get_source
    from myrmb_data.tasks import task_spec

    spec = task_spec(task)
    _positive("--count", count)
    check_writable(out, force=True)
    batch = get_source(source).references(spec.name, range(count), seed, stream="preview")
    write_png(out, contact_sheet(batch, list(range(count))))
    typer.echo(f"wrote {out}")


@app.command("show-distortions")
def show_distortions(
    out: Path = typer.Option(..., "--out", help="PNG file to write"),
    task: str = TaskOpt,
    seed: int = SeedOpt,
    view: str = typer.Option(None, "--view", help="camera view (default: the task's first)"),
    index: int = typer.Option(0, "--index", help="which reference sample"),
    source: str = SourceOpt,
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
    check_writable(out, force=True)
    batch = get_source(source).references(spec.name, [index], seed)
    image = batch.arrays[f"images/{view}"][0]
    write_png(out, distortion_sheet(image, seed, (spec.name, index, view)))
    typer.echo(f"wrote {out}")


@app.command("source-report")
def source_report(
    count: int = typer.Option(4000, "--count", help="samples per task"),
    seed: int = SeedOpt,
    source: str = SourceOpt,
    as_json: bool = typer.Option(False, "--json", help="print JSON"),
) -> None:
    """How far the labels can be guessed without images: skill balance, majority baseline, z-only R^2."""
    from myrmb_data.sources import get_source
    from myrmb_data.sources.report import report

    _positive("--count", count)
    src = get_source(source)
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


@app.command()
def card(check: bool = typer.Option(False, "--check", help="fail if DATASET_CARD.md is out of date")) -> None:
    """Rewrite the generated tables of DATASET_CARD.md from the code."""
    from myrmb_data.card import CARD, update

    current = update(CARD, check=check)
    if check and not current:
        raise MyRMBError(f"{CARD}: generated blocks are out of date; run `myrmb card`")
    typer.echo(f"{CARD}: {'up to date' if current else 'updated'}")


def main(argv: list[str] | None = None) -> None:
    """Entry point: user errors become one line on stderr and exit status 2."""
    try:
        app(args=argv, standalone_mode=False)
    except MyRMBError as exc:
        print(f"myrmb: error: {exc}", file=sys.stderr)
        sys.exit(2)
    except click.exceptions.UsageError as exc:
        print(f"myrmb: error: {exc.format_message()}", file=sys.stderr)
        sys.exit(2)
    except click.exceptions.Abort:
        print("myrmb: aborted", file=sys.stderr)
        sys.exit(130)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)


if __name__ == "__main__":
    main()
