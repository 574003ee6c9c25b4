"""``myrmb train-iqa``: train a learned IQA model on the train split of a MyRMB build.

Each epoch draws its sample order (or, with ``samples_per_epoch``, its subset) from
``rng(seed, "iqa-epoch", task, epoch)``, so epoch e is the same whether or not the run was interrupted
before it. After every epoch three files are written atomically beside ``--out``:

- ``<out>`` the checkpoint with the best validation loss so far (what predict-iqa and eval-iqa load);
- ``<stem>.last.pt`` the resume state (weights, AdamW and schedule state, history, best loss);
- ``<stem>.log.csv`` epoch, train loss, val loss, best flag, seconds.

A killed run continues with ``--resume`` from the last finished epoch and ends where an uninterrupted one
would. The resume state is removed when the run finishes.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from myrmb_data.core import checkpoints
from myrmb_data.core.errors import MyRMBError, setting
from myrmb_data.core.fileio import atomic_target, check_writable
from myrmb_data.core.seeding import shuffled
from myrmb_data.core.training import Optimisation, Trainer, is_main
from myrmb_data.iqa.learned import (
    IQAConfig,
    build_model,
    load_trainable,
    new_info,
    read_iqa_checkpoint,
    save_iqa,
    to_batch,
    trainable_state,
)
from myrmb_data.store import dataset_digest
from myrmb_data.store.dataset import MyRMBDataset
from myrmb_data.tasks.presets import IQATraining

RESUME_FORMAT = "myrmb-iqa-resume/1"


def side_files(out: Path) -> tuple[Path, Path]:
    """(resume state, CSV log) of a training run writing ``out``."""
    out = Path(out)
    return out.with_name(out.stem + ".last.pt"), out.with_name(out.stem + ".log.csv")


def best_so_far(out: Path) -> Path:
    """Where a run keeps its best checkpoint until it finishes; only then is it published at ``out``, so
    ``--force`` keeps an old ``out`` whole until the new run is complete."""
    out = Path(out)
    return out.with_name(out.stem + ".best.pt")


def epoch_rows(n: int, seed: int, task: str, epoch: int, per_epoch: int | None) -> np.ndarray:
    return shuffled(n, per_epoch, seed, "iqa-epoch", task, epoch)


def val_rows(n: int, seed: int, task: str, limit: int | None) -> np.ndarray:
    return np.sort(shuffled(n, limit, seed, "iqa-val", task))


def mse_loss(out: torch.Tensor, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    return ((out.float() - batch["q"].float()) ** 2).mean()


def val_loss(trainer: Trainer, collate, rows: np.ndarray, tr: IQATraining) -> float:
    total = 0.0
    for out, b in trainer.predict(rows, collate, batch=max(tr.batch, 64)):
        total += float(mse_loss(out, b)) * len(b["q"])
    return total / len(rows)


def _check_outputs(out: Path, dataset: Path, *, resume: bool, force: bool) -> None:
    """Before any work: a resume needs its state; a new run neither drops an interrupted one's state
    nor replaces another run's checkpoint, log or best checkpoint without ``force``."""
    state_path, csv_path = side_files(out)
    if resume and not state_path.is_file():
        raise MyRMBError(
            f"{out}: no resume state beside it ({state_path.name}); nothing to resume: drop "
            f"{setting('resume', True)}"
        )
    if not resume and state_path.exists() and not force:
        raise MyRMBError(
            f"{state_path}: an interrupted run left its resume state; pass {setting('resume', True)} to "
            "continue it "
            f"or {setting('force', True)} to start over"
        )
    check_writable(out, force, inputs=[dataset])
    if not resume:
        for side in (csv_path, best_so_far(out)):
            check_writable(side, force, inputs=[dataset])


def _resume(trainer: Trainer, state_path: Path, info: dict, log: Callable[[str], None]) -> int:
    """Load the resume state into ``trainer`` (refused if it was another run's); the epoch to start at."""
    # the data by its digest, not by the path it was given as (relative, absolute, a link)
    expect = {"config": info["config"], "training": info["training"]}
    expect["data"] = {k: v for k, v in info["data"].items() if k != "dataset"}
    start = trainer.load_state(state_path, RESUME_FORMAT, "IQA resume-state", expect, load_trainable)
    epochs = info["training"]["epochs"]
    log(f"resuming {state_path} at epoch {start + 1}/{epochs} (best val loss {trainer.history.best:.5f})")
    return start


def train_iqa(
    dataset: Path,
    cfg: IQAConfig,
    tr: IQATraining,
    out: Path,
    *,
    seed: int = 0,
    preset: str = "custom",
    resume: bool = False,
    force: bool = False,
    weights_dir: Path | None = None,
    device: str = "cpu",
    progress: Callable[[int], None] | None = None,
    log: Callable[[str], None] | None = None,
    on_epoch: Callable[[int], None] | None = None,
) -> dict:
    """Train, keep the best-validation checkpoint at ``out``; returns its info record. Under
    ``torchrun`` the processes share each batch (see ``training``); only rank 0 writes."""
    out = Path(out)
    if cfg.model == "mviqa":  # the preset sizes the network (``IQATraining.width``)
        cfg = replace(cfg, width=tr.width)
    state_path, csv_path = side_files(out)
    log = log if log is not None and is_main() else (lambda s: None)
    digest = dataset_digest(dataset)
    _check_outputs(out, dataset, resume=resume, force=force)
    keys = cfg.input_keys + ("q",)
    train_ds, val_ds, vrows, per_epoch = _splits(dataset, cfg, tr, seed, keys)
    steps_per_epoch = -(-per_epoch // tr.batch)

    torch.manual_seed(seed)
    model = build_model(cfg, weights_dir)
    opt = Optimisation(tr.lr, tr.weight_decay, pct_start=0.1, bf16=tr.bf16)
    trainer = Trainer(model, opt, total_steps=tr.epochs * steps_per_epoch, device=device)
    data = {"dataset": str(dataset), "dataset_digest": digest, "seed": seed, "train_samples": len(train_ds)}
    data.update(val_samples=len(vrows), samples_per_epoch=per_epoch)
    info = {**new_info(cfg, {"preset": preset, **tr.to_dict()}, data), "trained_on": trainer.runs_on()}
    start_epoch = _resume(trainer, state_path, info, log) if resume else 0

    for epoch in range(start_epoch, tr.epochs):
        t0 = time.perf_counter()
        order = epoch_rows(len(train_ds), seed, cfg.task, epoch, tr.samples_per_epoch)
        means = trainer.run_epoch(order, tr.batch, _collate(train_ds, keys), mse_loss, progress=progress)
        v = val_loss(trainer, _collate(val_ds, keys), vrows, tr)
        improved = trainer.end_epoch({"train_loss": means["loss"], "val_loss": v}, v, t0)
        info.update(history=trainer.history.epochs, best_val_loss=trainer.history.best)
        if is_main():
            _save_epoch(out, model, trainer, info, epoch if improved else None)
        best = "  (best)" if improved else ""
        log(f"{cfg.task} epoch {epoch + 1}/{tr.epochs}: train {means['loss']:.5f}  val {v:.5f}{best}")
        if on_epoch:
            on_epoch(epoch + 1)

    if not is_main():
        return info
    final = _finish(out, info, force)
    best_so_far(out).unlink()
    state_path.unlink(missing_ok=True)
    return final


def _collate(ds: MyRMBDataset, keys: tuple[str, ...]):
    return lambda rows: to_batch([ds[int(i)] for i in rows], keys)


def _splits(dataset: Path, cfg: IQAConfig, tr: IQATraining, seed: int, keys: tuple[str, ...]):
    """(train Dataset, val Dataset, the val rows scored each epoch, samples per epoch)."""
    train_ds, val_ds = (MyRMBDataset(dataset, cfg.task, split, keys=keys) for split in ("train", "val"))
    if len(train_ds) == 0 or len(val_ds) == 0:
        raise MyRMBError(f"{dataset}: the {cfg.task}-level train and val splits must both be non-empty")
    vrows = val_rows(len(val_ds), seed, cfg.task, tr.val_samples)
    per_epoch = len(epoch_rows(len(train_ds), seed, cfg.task, 0, tr.samples_per_epoch))
    return train_ds, val_ds, vrows, per_epoch


def _save_epoch(out: Path, model, trainer: Trainer, info: dict, best_epoch: int | None) -> None:
    """After every epoch: the best model so far (when this epoch is it), the resume state and the log."""
    state_path, csv_path = side_files(out)
    if best_epoch is not None:
        save_iqa(best_so_far(out), model, {**info, "best_epoch": best_epoch + 1})
    trainer.save_state(state_path, info, RESUME_FORMAT, trainable_state)
    _write_csv(csv_path, info["history"])


LOG_COLUMNS = ("epoch", "train_loss", "val_loss", "best", "seconds")


def _write_csv(path: Path, history: list[dict]) -> None:
    """The log, in ``LOG_COLUMNS``' order (a resumed run's history comes back from its state in key order)."""
    log = pd.DataFrame(history)
    log = log[[c for c in LOG_COLUMNS if c in log] + [c for c in log if c not in LOG_COLUMNS]]
    with atomic_target(path, force=True) as tmp:
        log.to_csv(tmp, index=False)


def _finish(out: Path, info: dict, force: bool) -> dict:
    """Publish the best checkpoint at ``out``, its record holding the whole run's history."""
    best_info, state = read_iqa_checkpoint(best_so_far(out))
    best_info.update(history=info["history"], best_val_loss=info["best_val_loss"], finished=True)
    checkpoints.save(out, best_info, {"state_dict": state}, force=force)
    return best_info
