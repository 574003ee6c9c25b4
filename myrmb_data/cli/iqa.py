"""Commands of the IQA benchmark: score methods, train and apply the learned model, report tables."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from myrmb_data.cli import options as o
from myrmb_data.cli.app import app
from myrmb_data.cli.configs import from_config
from myrmb_data.iqa.config import EvalConfig, IQAConfig


@app.command("eval-iqa")
@from_config(EvalConfig)
def eval_iqa(
    dataset: Path = o.DatasetOpt,
    task: o.TaskOrBoth = typer.Option("both", "--task", help="the task(s) to score"),
    cfg: EvalConfig = None,
    checkpoint: list[Path] = typer.Option(
        None, "--checkpoint", help="with --method learned: an IQA checkpoint (once per task)"
    ),
    as_json: bool = typer.Option(False, "--json", help="print the result as JSON"),
    out: Path = typer.Option(None, "--out", help="write the result JSON here"),
    scores_out: Path = typer.Option(None, "--scores-out", help=o.SCORES_OUT_HELP),
    force: bool = o.ForceOpt,
) -> None:
    """Score an IQA method against MyRMB's quality labels: PLCC, SRCC, KRCC, RMSE, per type, intervals."""
    from myrmb_data.core.progress import StageTimer
    from myrmb_data.iqa.evaluate import format_result
    from myrmb_data.iqa.request import EvalRequest, run_eval, written_files

    req = EvalRequest(
        dataset, cfg, task, tuple(checkpoint or ()), out=out, scores_out=scores_out, force=force
    )
    results = run_eval(req, stage=StageTimer().stage)
    if as_json:
        typer.echo(json.dumps(results[0] if len(results) == 1 else results, indent=2))
        return
    lines = [*map(format_result, results), *(f"wrote {p}" for p in written_files(req, results))]
    typer.echo("\n".join(lines))


@app.command("train-iqa")
@from_config(IQAConfig)
def train_iqa_cmd(
    cfg: IQAConfig = None,
    dataset: Path = o.DatasetOpt,
    out: Path = typer.Option(..., "--out", help="checkpoint to write (best validation loss)"),
    preset: o.TrainPreset = typer.Option("cpu", "--preset", help="cpu: 6 short epochs (the leaderboard)"),
    seed: int = o.SeedOpt,
    resume: bool = typer.Option(False, "--resume", help="continue an interrupted run from <stem>.last.pt"),
    force: bool = typer.Option(False, "--force", help="overwrite --out and start over"),
    weights_dir: Path = o.ClipWeightsDirOpt,
    device: str = o.DeviceOpt,
) -> None:
    """Train the learned IQA model on the train split; keep the best-validation checkpoint.
    Under `torchrun --nproc-per-node N` the N processes share each batch (DDP)."""
    from myrmb_data.iqa.train import side_files, train_iqa
    from myrmb_data.tasks.presets import get_iqa_preset

    tr = get_iqa_preset(preset, cfg.task)
    with o.training_run(device) as (dev, timer, main):
        with timer.stage(f"train-iqa {cfg.task}", tr.steps()) as step:
            kw = dict(seed=seed, preset=preset, resume=resume, force=force, weights_dir=weights_dir)
            info = train_iqa(dataset, cfg, tr, out, device=dev, progress=step, log=typer.echo, **kw)
        if main:
            typer.echo(
                f"wrote {out}: best val loss {info['best_val_loss']:.5f} at epoch {info['best_epoch']}; "
                f"log {side_files(out)[1]}"
            )
            typer.echo(timer.summary())


@app.command("predict-iqa")
def predict_iqa_cmd(
    checkpoint: Path = typer.Argument(..., help="an IQA checkpoint from `myrmb train-iqa`"),
    dataset: Path = o.DatasetOpt,
    split: o.Split = o.SplitOpt,
    out: Path = typer.Option(..., "--out", help="CSV to write: sample_id,score"),
    include_references: bool = o.IncludeRefsOpt,
    weights_dir: Path = o.ClipWeightsDirOpt,
    device: str = o.DeviceOpt,
    force: bool = o.ForceOpt,
) -> None:
    """Predict the quality of every sample of a split (a predictions file for eval-iqa and submit)."""
    from myrmb_data.core.progress import StageTimer
    from myrmb_data.iqa.learned import write_predictions

    n = write_predictions(
        checkpoint,
        dataset,
        out,
        split=o.split_or_all(split),
        include_references=include_references,
        weights_dir=weights_dir,
        device=device,
        force=force,
        stage=StageTimer().stage,
    )
    typer.echo(f"wrote {n} predictions to {out}")


@app.command("gradient-maps")
def gradient_maps_cmd(
    checkpoint: Path = typer.Argument(..., help="an IQA checkpoint from `myrmb train-iqa`"),
    dataset: Path = o.DatasetOpt,
    out: Path = typer.Option(Path("gradient_maps"), "--out", help="folder for the PNG files"),
    ref: int = typer.Option(None, "--ref", help="reference index (default: the first of --split)"),
    level: int = typer.Option(3, "--level", min=1, max=5, help="distortion level shown"),
    split: o.Split = typer.Option("test", "--split", help="split to take the default reference from"),
    weights_dir: Path = o.ClipWeightsDirOpt,
    device: str = o.DeviceOpt,
    force: bool = o.ForceOpt,
) -> None:
    """Input-gradient saliency of the predicted score on every view, one reference, each distortion type."""
    from myrmb_data.iqa.saliency import gradient_maps

    paths = gradient_maps(
        checkpoint,
        dataset,
        out,
        ref_id=ref,
        level=level,
        split=split,
        weights_dir=weights_dir,
        device=device,
        force=force,
    )
    typer.echo(f"wrote {len(paths)} PNG files to {out} ({paths[-1].name} shows them all)")


@app.command()
def report(
    results: list[Path] = typer.Argument(..., help="result JSON files of eval-iqa"),
    out: Path = typer.Option(
        Path("iqa_table.md"), "--out", help="Markdown table (a .csv is written beside it)"
    ),
    force: bool = o.ForceOpt,
) -> None:
    """Gather eval-iqa result files into the paper's IQA table (Markdown and CSV)."""
    from myrmb_data.iqa.report import write_report

    typer.echo(write_report(results, out, force=force))


@app.command()
def methods(
    weights_dir: Path = o.WeightsDirOpt,
    ready: bool = typer.Option(False, "--ready", help="only the methods that can score here now"),
    as_json: bool = o.JsonOpt,
) -> None:
    """Every IQA method: full- or no-reference, which way is better, and whether it runs here (ready, or
    what it needs: weight files and where they go, a checkpoint, an extra, larger views)."""
    from myrmb_data.iqa.registry import describe_methods, method_line, methods_summary

    rows = describe_methods(weights_dir)
    shown = [m for m in rows if m["ready"]] if ready else rows
    if as_json:
        typer.echo(json.dumps(shown, indent=2))
        return
    typer.echo("\n".join(f"{method_line(m)}  ({m['description']})" for m in shown))
    typer.echo(methods_summary(rows) + ("; shown: the ready ones" if ready else ""))
