"""The one training loop: reference policies, learned IQA models and decision models all train here.

The caller gives the model, the sample order of each epoch (a seeded array of row numbers), a
``collate`` that turns rows into a batch of tensors, and a ``loss`` of the model's output and the batch.
The loop owns the rest: AdamW with a one-cycle schedule (``Optimisation``), batching, the device (the
batch is moved there, the forward runs under bf16 autocast when asked; on a GPU, DataLoader workers
collate into pinned memory), the epoch records and the best validation value (``end_epoch``; the
caller validates with ``predict``), resume state, progress, step logging and the out-of-memory hint.

Under ``torchrun`` (``WORLD_SIZE`` > 1) ``process_group`` joins the process group (NCCL on CUDA, gloo
on the CPU) and the loop wraps the model in ``DistributedDataParallel``: every process walks the same
seeded order and takes its own slice of each batch (rank r: rows r, r + N, ...), so N processes with
batch B/N each see what one process sees with batch B, and DDP's averaged gradient is the gradient of
the batch's mean loss up to floating-point reduction order. Only rank 0 writes (``is_main``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from myrmb_data.core import checkpoints, devices, kernels
from myrmb_data.core.errors import MyRMBError, setting

Batch = dict[str, torch.Tensor]


@dataclass(frozen=True)
class Optimisation:
    """AdamW with a one-cycle learning-rate schedule (peak ``lr``, warm-up ``pct_start`` of the steps)."""

    lr: float
    weight_decay: float
    pct_start: float = 0.1
    bf16: bool = False  # bf16 autocast of the forward pass (CPU AMX, CUDA); the loss is fp32


@dataclass
class History:
    """What a run has done so far: one record per finished epoch, the best validation value."""

    epochs: list[dict] = field(default_factory=list)
    best: float = float("inf")
    step_losses: list[float] = field(default_factory=list)  # the last epoch's, per step


# --- processes and devices ---------------------------------------------------------------------------


def world() -> tuple[int, int]:
    """(rank, world size) of this process: (0, 1) unless it runs in an initialised process group."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def is_main() -> bool:
    return world()[0] == 0


@contextlib.contextmanager
def process_group(device: str) -> Iterator[str]:
    """Join torchrun's process group when launched by it; yields this process's device.

    Outside torchrun it yields ``device`` unchanged. Under it, CUDA processes each take the GPU of
    their ``LOCAL_RANK`` (NCCL) and CPU processes use gloo.
    """
    size = int(os.environ.get("WORLD_SIZE", "1"))
    if size <= 1 or torch.distributed.is_initialized():
        yield device
        return
    cuda = torch.device(device).type == "cuda"
    if cuda:
        device = f"cuda:{int(os.environ.get('LOCAL_RANK', '0'))}"
        torch.cuda.set_device(device)
    torch.distributed.init_process_group("nccl" if cuda else "gloo")
    try:
        yield device
        # every rank done with its collectives before any tears its connections down (a gloo rank that
        # exits while its peer still closes the pair can abort; seen once in this project's CI)
        torch.distributed.barrier()
    finally:
        torch.distributed.destroy_process_group()


def to_device(batch: Batch, device: torch.device) -> Batch:
    if device.type == "cpu":
        return batch
    return {k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}


def autocast(device: torch.device, enabled: bool):
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=enabled)


def all_sum(values: list[float], device: torch.device) -> list[float]:
    """Element-wise sum over the processes (the values unchanged in a single process)."""
    if world()[1] == 1:
        return values
    t = torch.tensor(values, dtype=torch.float64, device=device)
    torch.distributed.all_reduce(t)
    return t.tolist()


def average_gradients(module: nn.Module) -> None:
    """Average ``module``'s gradients over the processes (for a module DDP does not wrap)."""
    size = world()[1]
    if size == 1:
        return
    for p in module.parameters():
        if p.grad is not None:
            torch.distributed.all_reduce(p.grad)
            p.grad /= size


@contextlib.contextmanager
def out_of_memory_hint(batch: int) -> Iterator[None]:
    """An out-of-memory error becomes one line that names the batch size to lower."""
    try:
        yield
    except torch.OutOfMemoryError:
        raise MyRMBError(
            f"out of device memory at batch size {batch}; lower the batch (a smaller {setting('batch')} or "
            "preset)"
        ) from None


# --- the loop -------------------------------------------------------------------------------------------


class Trainer:
    """Trains ``model`` over ``epochs`` passes of caller-given row orders; see the module docstring."""

    def __init__(
        self,
        model: nn.Module,
        opt: Optimisation,
        total_steps: int,
        device: str = "cpu",
        params: list[nn.Parameter] | None = None,
        loader_workers: int | None = None,
    ) -> None:
        kernels.mode()  # an unknown $MYRMB_KERNELS is refused by every training, not obeyed
        self.device = torch.device(device)
        cuda = self.device.type == "cuda"
        # on a GPU: bf16 autocast and channels-last always (tensor cores), and batches collated by
        # DataLoader workers into pinned memory; on the CPU the preset decides (bf16 only where the CPU
        # computes it in hardware: emulated bf16 is slower than fp32) and the main process collates,
        # which keeps CPU checkpoints bit-identical run to run
        self.model = (
            model.to(self.device, memory_format=torch.channels_last) if cuda else model.to(self.device)
        )
        self.cfg = dataclasses.replace(opt, bf16=cuda or (opt.bf16 and devices.bf16_native(self.device)))
        self.loader_workers = (
            loader_workers
            if loader_workers is not None
            else (min(8, (os.cpu_count() or 2) - 1) if cuda else 0)
        )
        params = params if params is not None else [p for p in model.parameters() if p.requires_grad]
        self.opt = torch.optim.AdamW(params, lr=opt.lr, weight_decay=opt.weight_decay)
        total = max(1, total_steps)
        # OneCycleLR divides by its warm-up length in steps minus one: a warm-up of exactly one step
        # (10 steps at pct_start 0.1) raises ZeroDivisionError, so such a warm-up is skipped
        pct = 0.0 if opt.pct_start * total == 1 else opt.pct_start
        self.sched = torch.optim.lr_scheduler.OneCycleLR(
            self.opt, max_lr=opt.lr, total_steps=total, pct_start=pct
        )
        self.rank, self.size = world()
        self.forward_model: nn.Module = model
        if self.size > 1:
            ids = [self.device.index] if self.device.type == "cuda" else None
            self.forward_model = nn.parallel.DistributedDataParallel(model, device_ids=ids)
        self.history = History()

    def runs_on(self) -> dict:
        """Where and how this loop computes, for a checkpoint's record: the preset asks for bf16, the
        device decides (fp32 on a CPU without bf16 hardware). On a CPU the intra-op thread count is
        recorded too: it changes the reduction order, and with it the trained weights (a decision
        model of the ``cpu`` preset, seed 0, reached accuracy 0.765 on one thread and 0.849 on two)."""
        where = {
            "device": str(self.device),
            "precision": "bf16" if self.cfg.bf16 else "fp32",
            "processes": self.size,
        }
        if self.device.type == "cpu":
            where["threads"] = torch.get_num_threads()
            where["kernels"] = torch.backends.cpu.get_cpu_capability()  # ``kernels.pin``
        return where

    def forward(self, batch: Batch) -> torch.Tensor:
        """The head output of the model on ``batch`` (already on the device), under autocast."""
        with autocast(self.device, self.cfg.bf16):
            out, _ = self.forward_model(batch)
        return out

    def predict(
        self, rows: np.ndarray, collate: Callable[[np.ndarray], Batch], batch: int = 64
    ) -> Iterator[tuple[torch.Tensor, Batch]]:
        """``predict`` with the model at the loop's resolved precision (validation and test passes)."""
        return predict(self.model, rows, collate, self.device, bf16=self.cfg.bf16, batch=batch)

    def my_rows(self, rows: np.ndarray) -> np.ndarray:
        """This process's slice of a batch's rows (all of them in a single process)."""
        return rows[self.rank :: self.size]

    def run_epoch(
        self,
        order: np.ndarray,
        batch: int,
        collate: Callable[[np.ndarray], Batch],
        loss: Callable[[torch.Tensor, Batch], torch.Tensor | tuple[torch.Tensor, dict[str, float]]],
        after_step: Callable[[], None] | None = None,
        progress: Callable[[int], None] | None = None,
        log_every: int = 0,
        log: Callable[[str], None] | None = None,
    ) -> dict[str, float]:
        """One pass over ``order`` in batches of ``batch`` rows; returns the per-sample means of the
        loss and of any sums the loss reports (e.g. ``{"c": c.sum()}`` -> ``{"c": mean c}``)."""
        self.model.train()
        sums: dict[str, float] = {"loss": 0.0}
        seen = 0
        self.history.step_losses = []
        steps = -(-len(order) // batch)
        with out_of_memory_hint(batch):
            for step, (rows, b) in enumerate(self.batches(order, batch, collate)):
                b = to_device(b, self.device)
                res = loss(self.forward(b), b)
                value, extra = res if isinstance(res, tuple) else (res, {})
                self.opt.zero_grad(set_to_none=True)
                value.backward()
                self.opt.step()
                self.sched.step()
                if after_step is not None:
                    after_step()
                local = float(value.detach())
                v = local
                if self.size > 1:  # the step's loss over the whole batch, not this process's slice
                    total, n = all_sum([local * len(rows), float(len(rows))], self.device)
                    v = total / n
                self.history.step_losses.append(v)
                sums["loss"] += local * len(rows)
                for k, x in extra.items():
                    sums[k] = sums.get(k, 0.0) + float(x)
                seen += len(rows)
                if progress is not None and self.rank == 0:
                    progress(1)
                if log and log_every and (step + 1) % log_every == 0 and self.rank == 0:
                    log(f"step {step + 1}/{steps} loss {np.mean(self.history.step_losses[-20:]):.4f}")
        keys = sorted(sums)
        totals = all_sum([sums[k] for k in keys] + [float(seen)], self.device)
        return {k: t / max(totals[-1], 1.0) for k, t in zip(keys, totals)}

    def batches(self, order: np.ndarray, batch: int, collate) -> Iterator[tuple[np.ndarray, Batch]]:
        """(this process's rows, their collated batch) for each batch of ``order``, in order; with
        ``loader_workers`` the batches are collated by a DataLoader's worker processes."""
        parts = []
        for a in range(0, len(order), batch):
            if len(order[a : a + batch]) >= self.size:  # else a last fragment too small to share
                parts.append(self.my_rows(order[a : a + batch]))
        if not self.loader_workers:
            yield from ((rows, collate(rows)) for rows in parts)
            return
        loader = torch.utils.data.DataLoader(
            _Collated(parts, collate),
            batch_size=None,
            num_workers=self.loader_workers,
            pin_memory=self.device.type == "cuda",
            multiprocessing_context="fork",  # the collate functions are closures over datasets
        )
        yield from zip(parts, loader)

    def end_epoch(self, record: dict, value: float | None, started: float) -> bool:
        """Append an epoch's record (with its validation ``value``); True if it is the best so far."""
        improved = value is not None and value < self.history.best
        if improved:
            self.history.best = value
        record = {"epoch": len(self.history.epochs) + 1, **record, "best": improved}
        record["seconds"] = round(time.perf_counter() - started, 2)
        self.history.epochs.append(record)
        return improved

    # -- resume state: the trainable weights, the optimiser and schedule, the history
    def state(self, trainable: Callable[[nn.Module], dict] | None = None) -> dict:
        weights = trainable(self.model) if trainable else self.model.state_dict()
        return {"model": weights, "optimizer": self.opt.state_dict(), "scheduler": self.sched.state_dict()}

    def save_state(self, path: Path, info: dict, fmt: str, trainable=None) -> None:
        if self.rank == 0:
            record = {
                **info,
                "format": fmt,
                "history": self.history.epochs,
                "best_val_loss": self.history.best,
            }
            checkpoints.save(path, record, self.state(trainable))

    def load_state(
        self,
        path: Path,
        fmt: str,
        what: str,
        expect: dict,
        load_model: Callable[[nn.Module, dict], None] | None = None,
    ) -> int:
        """Continue from a resume state written by ``save_state``; returns the epochs already done.
        The state's records under the keys of ``expect`` must hold it (same config, same data); for a
        record that is a dict, only the entries ``expect`` names are compared."""
        info, saved = checkpoints.read(path, fmt, what, ("model", "optimizer", "scheduler"))
        for key, value in expect.items():
            stored = info.get(key)
            if isinstance(value, dict) and isinstance(stored, dict):
                stored = {k: stored.get(k) for k in value}
            if stored != value:
                raise MyRMBError(
                    f"{path}: the interrupted run had a different {key}; pass {setting('force', True)} to "
                    "start over"
                )

        def load() -> None:
            (load_model or (lambda m, s: m.load_state_dict(s)))(self.model, saved["model"])
            self.opt.load_state_dict(saved["optimizer"])
            self.sched.load_state_dict(saved["scheduler"])

        checkpoints.load_weights(path, what, load)
        self.history.epochs = list(info["history"])
        self.history.best = float(info["best_val_loss"])
        return len(self.history.epochs)


class _Collated(torch.utils.data.Dataset):
    """Batch i of an epoch, collated in whichever process asks (a DataLoader worker)."""

    def __init__(self, parts: list[np.ndarray], collate) -> None:
        self.parts, self.collate = parts, collate

    def __len__(self) -> int:
        return len(self.parts)

    def __getitem__(self, i: int) -> Batch:
        return self.collate(self.parts[i])


@torch.no_grad()
def predict(
    model: nn.Module,
    rows: np.ndarray,
    collate: Callable[[np.ndarray], Batch],
    device: torch.device,
    bf16: bool = False,
    batch: int = 64,
) -> Iterator[tuple[torch.Tensor, Batch]]:
    """(head output as fp32 on the CPU, batch) over ``rows`` in eval mode: validation and tests."""
    model.eval()
    for a in range(0, len(rows), batch):
        b = to_device(collate(rows[a : a + batch]), device)
        with autocast(device, bf16):
            out, _ = model(b)
        yield out.float().cpu(), {k: v.cpu() if torch.is_tensor(v) else v for k, v in b.items()}
