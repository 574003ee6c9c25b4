"""Throughput of the one training loop (each of its three callers' models) and of label embedding, on
one device, against plain fp32 eager PyTorch (NCHW, no autocast) on the same device, in one run.

    python benchmarks/training.py [--device auto] [--batch 32] [--steps 6] [--width 32] [--compile]

"ours" is what the toolkit runs: ``training.Trainer`` with bf16 autocast and channels-last (reference
policies, decision models) or as the ``cpu`` IQA preset trains (bf16); labels as ``build.run_policy``
computes them (``presets.LABEL_PRECISION``, channels-last; deterministic kernels on a GPU). bf16 is used
only where the device computes it in hardware (``devices.bf16_native``: AMX or AVX-512 BF16 CPUs, GPUs);
on an AVX2-only CPU "ours" is fp32 channels-last, and ``--force-bf16`` times the emulated bf16 there.
The inputs are random uint8 views of the real size, so the figures are compute only (the data pipeline
is measured by benchmarks/read.py). The policies have the default build's judge width unless ``--width``
says otherwise (64: the paper's).
"""

from __future__ import annotations

import argparse
import copy
import time

import numpy as np
import torch
from embed import _plain_fp32 as plain_fp32  # the same peer as benchmarks/embed.py
from torch import nn

from myrmb_data.build import run_policy
from myrmb_data.core import devices
from myrmb_data.core.devices import device_name, resolve_device, resolve_precision
from myrmb_data.core.training import Optimisation, Trainer
from myrmb_data.iqa.learned import IQAConfig, build_model
from myrmb_data.judges.policy import GroupNorm, Policy, PolicyConfig, ViewReadouts, readout_loss
from myrmb_data.tasks import HISTORY_LEN, IMAGE_SIZE, SKILLS, task_spec
from myrmb_data.tasks.presets import JUDGE_WIDTH, LABEL_PRECISION


def fake_rows(task: str, n: int, seed: int = 0) -> dict[str, np.ndarray]:
    g = np.random.default_rng(seed)
    rows = {
        f"images/{v}": g.integers(0, 256, (n, IMAGE_SIZE, IMAGE_SIZE, 3), dtype=np.uint8)
        for v in task_spec(task).views
    }
    rows["z"] = g.random(n, dtype=np.float32)
    rows["history"] = g.integers(0, len(SKILLS) + 1, (n, HISTORY_LEN)).astype(np.int8)
    rows["skill"] = g.integers(0, len(SKILLS), n).astype(np.int8)
    rows["action"] = g.uniform(-0.9, 0.9, (n, 4)).astype(np.float32)
    rows["q"] = g.random(n, dtype=np.float32)
    return rows


def steps_per_second(model, loss, rows, batch: int, steps: int, device: str, bf16: bool) -> float:
    trainer = Trainer(model, Optimisation(1e-4, 1e-4, bf16=bf16), total_steps=10 * steps, device=device)

    def collate(idx):
        return {k: torch.from_numpy(np.ascontiguousarray(v[idx])) for k, v in rows.items()}

    order = np.arange(batch * steps) % len(rows["z"])
    trainer.run_epoch(order[: 2 * batch], batch, collate, loss)  # warm-up
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()
    t = time.perf_counter()
    trainer.run_epoch(order, batch, collate, loss)
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()
    return steps / (time.perf_counter() - t)


def best_of(fn, device: str, repeats: int = 3) -> float:
    """The fastest of ``repeats`` timed calls, after one warm-up."""
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        if torch.device(device).type == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t)
    return min(times)


def contiguous(model):
    return copy.deepcopy(model).to(memory_format=torch.contiguous_format)


def native_groupnorm(model):
    """A copy with torch's own ``nn.GroupNorm`` in place of ``policy.GroupNorm`` (same weights)."""
    model = copy.deepcopy(model)
    for name, mod in list(model.named_modules()):
        if isinstance(mod, GroupNorm):
            plain = nn.GroupNorm(mod.num_groups, mod.num_channels, mod.eps)
            plain.load_state_dict(mod.state_dict())
            model.set_submodule(name, plain.to(memory_format=torch.channels_last))
    return model


def line(what: str, ours: float, peer: float) -> str:
    return f"{what:<24} ours {ours:7.1f} samples/s  peer {peer:7.1f} samples/s  ratio {ours / peer:5.2f}"


def bench_task(
    task: str, batch: int, steps: int, label_rows: int, device: str, width: int, compile_too: bool = False
) -> None:
    cfg = PolicyConfig.for_task(task, width)
    rows = fake_rows(task, 2 * batch)

    def loss(out, b):
        return readout_loss(cfg, out, b)

    def mse(out, b):
        return ((out.float() - b["q"]) ** 2).mean()

    torch.manual_seed(0)
    policy = ViewReadouts(Policy(cfg)).to(memory_format=torch.channels_last)  # as a judge is trained
    peer = steps_per_second(contiguous(policy), loss, rows, batch, steps, device, False)
    ours = steps_per_second(policy, loss, rows, batch, steps, device, True)
    print(line(f"train policy {task}", ours * batch, peer * batch))
    native = steps_per_second(native_groupnorm(policy), loss, rows, batch, steps, device, True)
    print(line("  vs torch's GroupNorm", ours * batch, native * batch))
    if compile_too:  # not used by the toolkit: measured here to show what it would give
        compiled = copy.deepcopy(policy)
        compiled.compile()
        started = time.perf_counter()
        fast = steps_per_second(compiled, loss, rows, batch, steps, device, True)  # warm-up compiles
        print(line(f"  compiled vs ours {task}", fast * batch, ours * batch))
        print(f"{'':<24} (compiling and timing took {time.perf_counter() - started:.0f} s)")
    torch.manual_seed(0)
    iqa = build_model(IQAConfig(task))
    peer = steps_per_second(copy.deepcopy(iqa), mse, rows, batch, steps, device, False)
    ours = steps_per_second(iqa, mse, rows, batch, steps, device, True)
    print(line(f"train iqa {task}", ours * batch, peer * batch))
    labels = fake_rows(task, label_rows)
    policy = policy.policy.eval()
    peer = label_rows / best_of(lambda: plain_fp32(policy, labels, device=device), device)
    precision = resolve_precision(LABEL_PRECISION, device)
    ours = label_rows / best_of(lambda: run_policy(policy, labels, precision, device=device), device)
    print(line(f"label embed {task} ({precision})", ours, peer))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="auto")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--label-rows", type=int, default=256)
    ap.add_argument("--width", type=int, default=JUDGE_WIDTH, help="the policies' ResNet-18 base width")
    ap.add_argument("--compile", action="store_true", help="also time torch.compile of the policy")
    ap.add_argument("--force-bf16", action="store_true", help="bf16 even where the hardware emulates it")
    args = ap.parse_args()
    device = resolve_device(args.device)
    if args.force_bf16:  # the toolkit's one hardware probe, overridden for this process only
        devices.bf16_native = lambda device: True
    print(f"device {device_name(device)}, torch {torch.__version__}, {torch.get_num_threads()} threads")
    print(f"bf16 in hardware: {devices.bf16_native(device)}{' (forced on)' if args.force_bf16 else ''}")
    print(f"reference policies of width {args.width}")
    for task in ("high", "low"):
        bench_task(task, args.batch, args.steps, args.label_rows, device, args.width, args.compile)


if __name__ == "__main__":
    main()
