"""Commands of the leaderboard: submit a result, render the board, check it, print a template."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from myrmb_data.cli import options as o
from myrmb_data.cli.app import app, board_app
from myrmb_data.core.errors import MyRMBError


@app.command()
def submit(
    predictions: Path = typer.Argument(..., help="CSV sample_id,score over the test split of one task"),
    meta: Path = typer.Option(..., "--meta", help="metadata JSON (see `myrmb leaderboard template`)"),
    dataset: Path = typer.Option(Path("myrmb.h5"), "--dataset", help="the build the scores were made on"),
    board: Path = o.BoardOpt,
    replace: bool = typer.Option(False, "--replace", help="replace a submission of the same name and task"),
) -> None:
    """Validate and score a leaderboard submission, store it, and re-render the board."""
    from myrmb_data.iqa.evaluate import format_result
    from myrmb_data.leaderboard import submit as do_submit

    path = do_submit(predictions, meta, dataset, board=board, replace=replace)
    rec = json.loads(path.read_text())
    typer.echo(format_result({**rec["result"], "method": rec["meta"]["method"], "task": rec["meta"]["task"]}))
    typer.echo(f"stored {path}; rendered {board / 'README.md'}, index.html and leaderboard.json")


@board_app.command("render")
def board_render(board: Path = o.BoardOpt) -> None:
    """Rewrite README.md and index.html of the board from its stored submissions."""
    from myrmb_data.leaderboard import render

    md, page, js = render(board)
    typer.echo(f"wrote {md}, {page} and {js}")


@board_app.command("check")
def board_check(
    dataset: Path = typer.Option(Path("myrmb.h5"), "--dataset", help="the build the board was scored on"),
    board: Path = o.BoardOpt,
) -> None:
    """Rescore every stored submission; fail if any stored number differs."""
    from myrmb_data.leaderboard import check, load_submissions

    problems = check(board, dataset)
    if problems:
        raise MyRMBError(f"{len(problems)} problem(s): " + "; ".join(problems))
    typer.echo(f"{board}: all {len(load_submissions(board))} submissions rescore identically on {dataset}")


@board_app.command("rebase")
def board_rebase(
    dataset: Path = typer.Option(..., "--dataset", help="the build to move the board to"),
    board: Path = o.BoardOpt,
) -> None:
    """Move the board to another build: rescore every entry's stored predictions on it and rewrite the
    records and pages (a board holds one build; `submit` refuses an entry scored on another)."""
    from myrmb_data.leaderboard import rebase

    for slug, old, new in rebase(board, dataset):
        typer.echo(
            f"{slug}: SRCC {old['srcc']:.4f} -> {new['srcc']:.4f}, "
            f"RMSE {old['rmse']:.4f} -> {new['rmse']:.4f}"
        )
    typer.echo(f"{board}: every entry rescored on {dataset}")


@board_app.command("template")
def board_template(
    dataset: Path = typer.Option(Path("myrmb.h5"), "--dataset", help="the build you scored"),
    task: o.Task = o.TaskOpt,
) -> None:
    """Print a metadata JSON to fill in, with the build's digest and the task set."""
    from myrmb_data.leaderboard import metadata_template

    typer.echo(json.dumps(metadata_template(dataset, task), indent=2))
