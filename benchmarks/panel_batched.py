"""Would training a panel's K judges as one batched model be faster than training them one after another?

    python benchmarks/panel_batched.py [--task high] [--widths 8 16 32] [--judges 3] [--batch 32]

For each width it times one AdamW training step of the judges (``ViewReadouts(Policy)``, batch 32, fp32,
channels-last, ``JUDGE_THREADS`` threads, as ``reference_policy`` trains them) two ways, in one run:
- one by one: K separate steps, each judge on its own batch (what ``build-dataset --judges K`` does);
- batched: the K judges' parameters stacked (``torch.func.stack_module_state``) and one ``vmap``-ed
  forward and backward over the K batches, one optimiser over the stacked parameters (in NCHW:
  ``vmap`` cannot query the channels-last layout).
It prints the seconds per panel step each way and their ratio. Measured on a 2-core AMD EPYC
(AVX-512 F and BF16, no AMX; kernels pinned to AVX2), K=3, high level: batched/one-by-one 2.12 at width
8, 1.56 at 16, 1.47 at 32 (0.64, 1.89 and 4.94 s one by one): batching the panel is slower. The
inputs are random uint8 views of the real size: compute only (rendering the clean samples is apart).
"""

from __future__ import annotations

import argparse
import copy
import time
from unittest import mock

import numpy as np
import torch
from torch.func import functional_call, stack_module_state, vmap
from training import fake_rows

from myrmb_data.core import devices
from myrmb_data.judges import policy
from myrmb_data.judges.policy import Policy, PolicyConfig, ViewReadouts, readout_loss
from myrmb_data.judges.reference import JUDGE_THREADS, to_torch


def judges(task: str, width: int, k: int) -> list[ViewReadouts]:
    cfg = PolicyConfig.for_task(task, width)
    out = []
    for seed in range(k):
        torch.manual_seed(seed)
        out.append(ViewReadouts(Policy(cfg)).to(memory_format=torch.channels_last).train())
    return out


def one_by_one(models, batches, cfg) -> float:
    opts = [torch.optim.AdamW(m.parameters(), lr=1e-4) for m in models]

    def step():
        for m, o, b in zip(models, opts, batches):
            loss = readout_loss(cfg, m(b)[0], b)
            o.zero_grad(set_to_none=True)
            loss.backward()
            o.step()

    return timed(step)


def nchw(x: torch.Tensor) -> torch.Tensor:
    """``policy.images_to_input`` without its channels-last copy."""
    return (x.permute(0, 3, 1, 2).float() / 255.0 - policy.PIXEL_MEAN) / policy.PIXEL_STD


def batched(models, batches, cfg) -> float:
    # vmap cannot ask a tensor for its channels-last layout: the batched judges compute in NCHW, and
    # only while they are timed (the one-by-one peer of the next width trains as the toolkit does)
    with (
        mock.patch.object(policy, "images_to_input", nchw),
        mock.patch.object(policy.GroupNorm, "forward", torch.nn.GroupNorm.forward),
    ):
        return _batched(models, batches, cfg)


def _batched(models, batches, cfg) -> float:
    params, buffers = stack_module_state(models)
    base = copy.deepcopy(models[0]).to("meta")
    opt = torch.optim.AdamW(list(params.values()), lr=1e-4)
    stacked = {k: torch.stack([b[k] for b in batches]) for k in batches[0]}

    def loss_of(p, bu, b):
        return readout_loss(cfg, functional_call(base, (p, bu), (b,))[0], b)

    def step():
        loss = vmap(loss_of)(params, buffers, stacked).sum()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return timed(step)


def timed(step, steps: int = 4) -> float:
    step()  # warm-up
    t = time.perf_counter()
    for _ in range(steps):
        step()
    return (time.perf_counter() - t) / steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="high")
    ap.add_argument("--widths", type=int, nargs="+", default=[8, 16, 32])
    ap.add_argument("--judges", type=int, default=3)
    ap.add_argument("--batch", type=int, default=32)
    args = ap.parse_args()
    with devices.torch_threads(JUDGE_THREADS):
        print(
            f"{args.task}, K={args.judges} judges, batch {args.batch}, {torch.get_num_threads()} threads, "
            f"kernels {torch.backends.cpu.get_cpu_capability()}"
        )
        print("width  one-by-one s/step  batched s/step  batched/one-by-one")
        for width in args.widths:
            cfg = PolicyConfig.for_task(args.task, width)
            rows = [to_torch(fake_rows(args.task, args.batch, seed)) for seed in range(args.judges)]
            keys = set(cfg.input_keys) | {"skill", "action"}
            rows = [{k: v for k, v in r.items() if k in keys} for r in rows]
            a = one_by_one(judges(args.task, width, args.judges), rows, cfg)
            b = batched(judges(args.task, width, args.judges), rows, cfg)
            print(f"{width:5d}  {a:17.3f}  {b:14.3f}  {b / a:18.2f}", flush=True)


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
