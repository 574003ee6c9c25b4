"""Commands that train decision-making models: the frozen reference policies and the framework's."""

from __future__ import annotations

from pathlib import Path

import typer

from myrmb_data.cli import options as o
from myrmb_data.cli.app import app, experiment_app
from myrmb_data.cli.configs import from_config
from myrmb_data.learning.config import DecisionConfig


@app.command("train-reference-policy")
def train_reference_policy_cmd(
    task: o.Task = o.TaskOpt,
    out: Path = typer.Option(..., "--out", help="checkpoint file to write"),
    source: str = o.SourceOpt,
    trust_pickle: bool = o.TrustOpt,
    preset: o.BuildPreset = typer.Option("paper", "--preset", help="whose training settings to use"),
    seed: int = o.SeedOpt,
    device: str = o.DeviceOpt,
    force: bool = o.ForceOpt,
    workers: int = o.WorkersOpt,
) -> None:
    """Train a frozen reference policy (Luo et al.'s architecture) on clean data.
    Under `torchrun --nproc-per-node N` the N processes share each batch (DDP)."""
    from myrmb_data.judges.reference import train_and_save
    from myrmb_data.sources import get_source
    from myrmb_data.tasks.presets import get_preset

    train = get_preset(preset).policy(task)
    with o.training_run(device) as (dev, timer, main):
        with timer.stage(f"train policy {task}", train.steps) as step:
            src = get_source(source, trust_pickle)
            kw = dict(seed=seed, workers=o.workers(workers), device=dev, force=force, progress=step)
            info, sha = train_and_save(task, src, train, out, **kw)
        if main:
            held_out = ", ".join(f"{k.replace('_', ' ')} {v:.4f}" for k, v in info["metrics"].items())
            typer.echo(f"wrote {out} (sha256 {sha}); held-out {held_out}")
            typer.echo(timer.summary())


@app.command("freeze-judge")
def freeze_judge_cmd(
    checkpoint: Path = typer.Argument(..., help="a checkpoint of myrmb train-reference-policy"),
    out: Path = typer.Option(..., "--out", help="the shippable judge to write"),
    force: bool = o.ForceOpt,
) -> None:
    """Store a trained reference policy as a shippable judge: its large weight tensors in fp16 (the
    stored weights are then the judge; labels are still computed in fp32)."""
    from myrmb_data.judges.frozen import freeze

    sha, _ = freeze(checkpoint, out, force=force)
    typer.echo(f"wrote {out} (sha256 {sha})")


@app.command("train-policy")
@from_config(DecisionConfig)
def train_policy_cmd(
    cfg: DecisionConfig = None,
    iqa: Path = typer.Option(None, "--iqa", help="IQA checkpoint of this task (`myrmb train-iqa`)"),
    dataset: Path = o.DatasetOpt,
    preset: o.TrainPreset = typer.Option("cpu", "--preset", help="training settings"),
    seed: int = o.SeedOpt,
    out: Path = typer.Option(..., "--out", help="checkpoint to write (best validation loss)"),
    device: str = o.DeviceOpt,
    force: bool = o.ForceOpt,
) -> None:
    """Train a decision model with the confidence-based framework (or its baseline variants).
    Under `torchrun --nproc-per-node N` the N processes share each batch (DDP)."""
    from myrmb_data.learning.confidence import train_policy
    from myrmb_data.tasks.presets import get_decision_preset

    tr = get_decision_preset(preset, cfg.task)
    with o.training_run(device) as (dev, timer, main):
        with timer.stage(f"train-policy {cfg.task} {cfg.variant}", tr.steps()) as step:
            kw = dict(seed=seed, iqa_checkpoint=iqa, device=dev, force=force, progress=step)
            res = train_policy(dataset, cfg, tr, out, log=typer.echo if main else None, **kw)
        if main:
            typer.echo(f"wrote {out}: test {res['test']} (best val loss {res['best_val_loss']:.4f})")
            typer.echo(timer.summary())


@experiment_app.command("decision")
def experiment_decision(
    dataset: Path = o.DatasetOpt,
    iqa: list[Path] = typer.Option(..., "--iqa", help="IQA checkpoint, once per task to run"),
    preset: o.TrainPreset = typer.Option("cpu", "--preset", help="cpu: 58 min on 2 AVX2 cores (fp32)"),
    seeds: int = typer.Option(3, "--seeds", min=1, max=100, help="seeds per variant"),
    out: Path = typer.Option(Path("decision"), "--out", help="folder for the tables and the figure"),
    device: str = o.DeviceOpt,
    force: bool = o.ForceOpt,
    resume: bool = typer.Option(False, "--resume", help="continue an interrupted experiment in --out"),
) -> None:
    """Train every variant with the same seeds; write the decision tables and the quality-group figure.
    A killed experiment continues with --resume (only its unfinished runs are trained)."""
    from myrmb_data.core.progress import StageTimer
    from myrmb_data.iqa.request import checkpoints_by_task
    from myrmb_data.learning.experiment import run_experiment, runs_plan

    by_task = checkpoints_by_task(iqa)
    timer = StageTimer()
    with timer.stage("decision experiment", len(runs_plan(list(by_task))) * seeds) as step:
        kw = dict(preset=preset, seeds=seeds, device=device, force=force, resume=resume)
        run_experiment(dataset, by_task, out, log=typer.echo, progress=step, **kw)
    typer.echo((out / "decision_table.md").read_text())
    typer.echo(f"wrote {out}/: decision_table, quality_embedding, quality_groups (.md/.csv/.png), runs.csv")
    typer.echo(timer.summary())
