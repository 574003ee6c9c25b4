"""Training under torchrun (issue 19): two CPU processes (gloo) against one, on the installed CLI."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
import torch

from myrmb_data.iqa.learned import read_iqa_checkpoint


def _myrmb(args, cwd, launcher=()):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [*launcher, "-m", "myrmb_data", *args] if launcher else ["myrmb", *args]
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


@pytest.mark.slow
@pytest.mark.skipif(not torch.distributed.is_available(), reason="this torch has no torch.distributed")
def test_train_iqa_under_torchrun_resumes_and_matches_one_process(tiny_build, tmp_path):
    """One process trains an epoch and is stopped; two processes resume and finish the run equal to a
    whole one-process run (one torchrun launch covers both the split batches and the resume)."""
    path, _ = tiny_build
    from myrmb_data.iqa.learned import IQAConfig
    from myrmb_data.iqa.train import train_iqa
    from myrmb_data.tasks.presets import get_iqa_preset

    tr = get_iqa_preset("tiny", "low")
    train_iqa(path, IQAConfig("low"), tr, tmp_path / "one.pt", preset="tiny")  # the whole run, one process

    class Stopped(Exception):
        pass

    def stop(epoch):
        raise Stopped

    with pytest.raises(Stopped):
        train_iqa(path, IQAConfig("low"), tr, tmp_path / "two.pt", preset="tiny", on_epoch=stop)
    common = ["train-iqa", "--task", "low", "--preset", "tiny", "--dataset", str(path), "--device", "cpu"]
    torchrun = (sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2")
    two = _myrmb([*common, "--out", "two.pt", "--resume"], tmp_path, torchrun)
    assert two.returncode == 0, two.stderr
    # only rank 0 writes and prints
    assert two.stdout.count("resuming") == 1 and two.stdout.count("wrote two.pt") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["one.log.csv", "one.pt", "two.log.csv", "two.pt"]
    assert not list(tmp_path.glob("*.partial")) and not list(tmp_path.glob(".*.partial"))
    # the same batches, split over two processes: the same run up to floating-point reduction order
    log1, log2 = (pd.read_csv(tmp_path / f"{n}.log.csv") for n in ("one", "two"))
    assert list(log2.epoch) == [1, 2, 3]
    assert np.allclose(log1.val_loss, log2.val_loss, rtol=1e-3)
    assert np.allclose(log1.train_loss, log2.train_loss, rtol=1e-3)
    assert list(log1.best) == list(log2.best)
    (i1, s1), (i2, s2) = read_iqa_checkpoint(tmp_path / "one.pt"), read_iqa_checkpoint(tmp_path / "two.pt")
    assert i1["best_epoch"] == i2["best_epoch"] and s1.keys() == s2.keys()
    worst = max((s1[k].float() - s2[k].float()).abs().max().item() for k in s1)
    assert worst < 5e-3  # AdamW normalises each update: ~1e-7 gradient rounding moves small weights ~1e-4


@pytest.mark.slow
@pytest.mark.skipif(not torch.distributed.is_available(), reason="this torch has no torch.distributed")
def test_train_reference_policy_and_train_policy_under_torchrun(tiny_build, tmp_path, train_tiny_judge):
    path, _ = tiny_build
    torchrun = (sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2")
    from myrmb_data.judges.reference import load_checkpoint

    ref = ["train-reference-policy", "--task", "low", "--preset", "tiny", "--device", "cpu", "--seed", "3"]
    train_tiny_judge("low", tmp_path / "one.pt", seed=3)
    two = _myrmb([*ref, "--out", "two.pt"], tmp_path, torchrun)
    assert two.returncode == 0, two.stderr
    assert two.stdout.count("wrote two.pt") == 1

    i1, i2 = (load_checkpoint(tmp_path / f"{n}.pt")[1] for n in ("one", "two"))
    # the policy trains under bf16 autocast: the halved per-process batch changes bf16 rounding (measured
    # 3.0e-3 on the MAE and 2.3e-3 on the loss after the tiny preset's 4 AdamW steps, on an AMX CPU with
    # the tiny models at the paper's width; where bf16 is not native the run is fp32; the loop itself
    # is exact in fp32: test_the_loop_with_two_processes_equals_one_in_fp32)
    assert i1["metrics"]["mae"] == pytest.approx(i2["metrics"]["mae"], rel=5e-3)
    assert i1["metrics"]["final_loss"] == pytest.approx(i2["metrics"]["final_loss"], rel=5e-3)
    dec = [
        "train-policy",
        "--task",
        "high",
        "--variant",
        "baseline",
        "--preset",
        "tiny",
        "--dataset",
        str(path),
    ]
    res = _myrmb([*dec, "--device", "cpu", "--out", "dec.pt"], tmp_path, torchrun)
    assert res.returncode == 0, res.stderr
    assert res.stdout.count("wrote dec.pt") == 1 and (tmp_path / "dec.pt").is_file()


class _Tiny(torch.nn.Module):
    """A model with the loop's (head output, embedding) interface."""

    def __init__(self) -> None:
        super().__init__()
        self.net = torch.nn.Sequential(torch.nn.Linear(6, 16), torch.nn.Tanh(), torch.nn.Linear(16, 1))

    def forward(self, batch):
        out = self.net(batch["x"]).squeeze(1)
        return out, out


def _fit_tiny(rank: int = 0, size: int = 1, init: str = "", loader_workers: int = 0) -> dict:
    from myrmb_data.core.training import Optimisation, Trainer

    if size > 1:
        torch.distributed.init_process_group("gloo", init_method=init, rank=rank, world_size=size)
    g = np.random.default_rng(0)
    x, y = g.normal(size=(40, 6)).astype(np.float32), g.normal(size=40).astype(np.float32)
    torch.manual_seed(0)
    trainer = Trainer(_Tiny(), Optimisation(1e-2, 1e-4), total_steps=40, loader_workers=loader_workers)
    for epoch in range(2):
        order = np.random.default_rng(epoch).permutation(40)
        means = trainer.run_epoch(
            order,
            8,
            lambda rows: {"x": torch.from_numpy(x[rows]), "y": torch.from_numpy(y[rows])},
            lambda out, b: ((out - b["y"]) ** 2).mean(),
        )
    state = {k: v.clone() for k, v in trainer.model.state_dict().items()}
    if size > 1:
        torch.distributed.barrier()  # as ``training.process_group`` does before tearing down
        torch.distributed.destroy_process_group()
    return {"state": state, "loss": means["loss"], "steps": list(trainer.history.step_losses)}


def _worker(rank: int, size: int, init: str, out: str) -> None:
    res = _fit_tiny(rank, size, init)
    if rank == 0:
        torch.save(res, out)


@pytest.mark.slow
@pytest.mark.skipif(not torch.distributed.is_available(), reason="this torch has no torch.distributed")
def test_the_loop_with_two_processes_equals_one_in_fp32(tmp_path):
    """The loop's arithmetic: each process takes half of every batch, DDP averages the gradients; in fp32
    the result equals one process's with the whole batch up to float32 reduction order."""
    one = _fit_tiny()
    out = tmp_path / "two.pt"
    init = f"file://{tmp_path / 'rendezvous'}"
    torch.multiprocessing.spawn(_worker, args=(2, init, str(out)), nprocs=2, join=True)
    two = torch.load(out, weights_only=True)
    for k, v in one["state"].items():
        assert torch.allclose(v, two["state"][k], rtol=1e-5, atol=1e-6), k
    assert two["loss"] == pytest.approx(one["loss"], rel=1e-6)
    assert np.allclose(two["steps"], one["steps"], rtol=1e-6)


def test_dataloader_workers_give_the_same_training(tmp_path):
    """``loader_workers`` (what a GPU run uses, with pinned memory) collates in worker processes; the
    batches, and so the trained weights, are the same as collating in the main process."""
    main = _fit_tiny()
    workers = _fit_tiny(loader_workers=2)
    for k, v in main["state"].items():
        assert torch.equal(v, workers["state"][k]), k
    assert workers["steps"] == main["steps"]


def test_out_of_memory_is_one_line_naming_the_batch():
    from myrmb_data.core.errors import MyRMBError
    from myrmb_data.core.training import Optimisation, Trainer

    def loss(out, b):
        raise torch.OutOfMemoryError("CUDA out of memory. Tried to allocate 2.00 GiB")

    trainer = Trainer(_Tiny(), Optimisation(1e-2, 1e-4), total_steps=40)
    x = torch.zeros(16, 6)
    with pytest.raises(MyRMBError, match="out of device memory at batch size 8; lower the batch"):
        trainer.run_epoch(np.arange(16), 8, lambda rows: {"x": x[rows]}, loss)


@pytest.mark.parametrize("total", [1, 2, 9, 10, 11, 20])
def test_any_number_of_steps_trains_with_a_one_cycle_schedule(total):
    # 10 steps at pct_start 0.1 is a one-step warm-up, on which torch's OneCycleLR divides by zero
    from myrmb_data.core.training import Optimisation, Trainer

    trainer = Trainer(_Tiny(), Optimisation(1e-2, 1e-4, pct_start=0.1), total_steps=total)
    x, y = torch.randn(8 * total, 6), torch.randn(8 * total)
    lrs = []
    trainer.run_epoch(
        np.arange(8 * total),
        8,
        lambda rows: {"x": x[rows], "y": y[rows]},
        lambda out, b: ((out - b["y"]) ** 2).mean(),
        progress=lambda _: lrs.append(trainer.opt.param_groups[0]["lr"]),
    )
    assert len(trainer.history.step_losses) == total
    assert np.isfinite(trainer.history.step_losses).all() and max(lrs) <= 1e-2 * (1 + 1e-9)
    if total >= 9:  # warmed up and annealed
        assert max(lrs) > 1e-2 / 2 and lrs[-1] < 1e-2 / 10
