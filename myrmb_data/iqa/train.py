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

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from torch import nn

from myrmb_data import checkpoints
from myrmb_data.dataset import MyRMBDataset
from myrmb_data.errors import MyRMBError
from myrmb_data.fileio import atomic_target, check_writable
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
from myrmb_data.presets import IQATraining
from myrmb_data.seeding import shuffled
from myrmb_data.store import dataset_digest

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


def batches(ds: MyRMBDataset, rows: np.ndarray, size: int, keys: tuple[str, ...]):
    for a in range(0, len(rows), size):
        yield to_batch([ds[int(i)] for i in rows[a : a + size]], keys)


def mse_loss(model: nn.Module, batch: dict[str, torch.Tensor], bf16: bool) -> torch.Tensor:
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        pred, _ = model(batch)
    return ((pred.float() - batch["q"].float()) ** 2).mean()


@torch.no_grad()
def val_loss(model: nn.Module, ds: MyRMBDataset, rows: np.ndarray, cfg: IQAConfig, tr: IQATraining) -> float:
    model.eval()
    total = 0.0
    for b in batches(ds, rows, max(tr.batch, 64), cfg.input_keys + ("q",)):
        total += float(mse_loss(model, b, tr.bf16)) * len(b["q"])
    return total / len(rows)


def train_iqa(
    dataset: Path,
    cfg: IQAConfig,
    tr: IQATraining,
    out: Path,
    seed: int = 0,
    preset: str = "custom",
    resume: bool = False,
    force: bool = False,
    weights_dir: Path | None = None,
    progress: Callable[[int], None] | None = None,
    log: Callable[[str], None] | None = None,
    on_epoch: Callable[[int], None] | None = None,
) -> dict:
    """Train, keep the best-validation checkpoint at ``out``; returns its info record."""
    out = Path(out)
    state_path, csv_path = side_files(out)
    log = log or (lambda s: None)
    digest = dataset_digest(dataset)
    if resume:
        if not state_path.is_file():
            raise MyRMBError(f"{state_path}: no resume state (nothing to resume; drop --resume)")
        check_writable(out, force, inputs=[dataset])
    elif state_path.exists() and not force:
        raise MyRMBError(
            f"{state_path}: an interrupted run left its resume state; pass --resume to continue it "
            "or --force to start over"
        )
    else:
        check_writable(out, force, inputs=[dataset])

    train_ds = MyRMBDataset(dataset, cfg.task, "train", keys=cfg.input_keys + ("q",))
    val_ds = MyRMBDataset(dataset, cfg.task, "val", keys=cfg.input_keys + ("q",))
    if len(train_ds) == 0 or len(val_ds) == 0:
        raise MyRMBError(f"{dataset}: the {cfg.task}-level train and val splits must both be non-empty")
    vrows = val_rows(len(val_ds), seed, cfg.task, tr.val_samples)
    per_epoch = len(epoch_rows(len(train_ds), seed, cfg.task, 0, tr.samples_per_epoch))
    steps_per_epoch = -(-per_epoch // tr.batch)

    torch.manual_seed(seed)
    model = build_model(cfg, weights_dir)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=tr.lr, weight_decay=tr.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=tr.lr, total_steps=tr.epochs * steps_per_epoch, pct_start=0.1
    )
    data = {
        "dataset": str(dataset),
        "dataset_digest": digest,
        "seed": seed,
        "train_samples": len(train_ds),
        "val_samples": len(vrows),
        "samples_per_epoch": per_epoch,
    }
    info = new_info(cfg, {"preset": preset, **tr.to_dict()}, data)
    start_epoch, best = 0, float("inf")
    if resume:
        saved_info, saved = checkpoints.read(
            state_path, RESUME_FORMAT, "IQA resume-state", ("model", "optimizer", "scheduler")
        )
        for key in ("config", "training", "data"):
            if saved_info.get(key) != info[key]:
                raise MyRMBError(
                    f"{state_path}: the interrupted run had a different {key} "
                    f"({json.dumps(saved_info.get(key), sort_keys=True)[:160]}); pass --force to start over"
                )
        load_trainable(model, saved["model"])
        opt.load_state_dict(saved["optimizer"])
        sched.load_state_dict(saved["scheduler"])
        info["history"] = saved_info["history"]
        start_epoch, best = len(info["history"]), saved_info["best_val_loss"]
        log(f"resuming {state_path} at epoch {start_epoch + 1}/{tr.epochs} (best val loss {best:.5f})")

    keys = cfg.input_keys + ("q",)
    for epoch in range(start_epoch, tr.epochs):
        t0 = time.perf_counter()
        model.train()
        losses = []
        order = epoch_rows(len(train_ds), seed, cfg.task, epoch, tr.samples_per_epoch)
        for b in batches(train_ds, order, tr.batch, keys):
            loss = mse_loss(model, b, tr.bf16)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            losses.append(float(loss.detach()) * len(b["q"]))
            if progress:
                progress(1)
        train_loss = sum(losses) / per_epoch
        v = val_loss(model, val_ds, vrows, cfg, tr)
        improved = v < best
        best = min(best, v)
        info["history"].append(
            {
                "epoch": epoch + 1,
                "train_loss": train_loss,
                "val_loss": v,
                "best": improved,
                "seconds": round(time.perf_counter() - t0, 2),
            }
        )
        info["best_val_loss"] = best
        if improved:
            save_iqa(best_so_far(out), model, {**info, "best_epoch": epoch + 1})
        _save_state(state_path, model, opt, sched, info)
        _write_csv(csv_path, info["history"])
        log(
            f"{cfg.task} epoch {epoch + 1}/{tr.epochs}: train {train_loss:.5f}  val {v:.5f}"
            + ("  (best)" if improved else "")
        )
        if on_epoch:
            on_epoch(epoch + 1)

    final = _finish(out, info, force)
    best_so_far(out).unlink()
    state_path.unlink(missing_ok=True)
    return final


def _save_state(path: Path, model: nn.Module, opt, sched, info: dict) -> None:
    state = {"model": trainable_state(model), "optimizer": opt.state_dict(), "scheduler": sched.state_dict()}
    checkpoints.save(path, {**info, "format": RESUME_FORMAT}, state)


def _write_csv(path: Path, history: list[dict]) -> None:
    with atomic_target(path, force=True) as tmp:
        pd.DataFrame(history).to_csv(tmp, index=False)


def _finish(out: Path, info: dict, force: bool) -> dict:
    """Publish the best checkpoint at ``out``, its record holding the whole run's history."""
    best_info, state = read_iqa_checkpoint(best_so_far(out))
    best_info.update(history=info["history"], best_val_loss=info["best_val_loss"], finished=True)
    checkpoints.save(out, best_info, {"state_dict": state}, force=force)
    return best_info
