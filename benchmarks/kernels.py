"""What pinning the CPU kernels (``myrmb_data.kernels``) costs: judge training and label embedding with
the pinned AVX2 kernels against the CPU's own (``MYRMB_KERNELS=native``), in one run, each in a fresh
process (the kernels are chosen when torch starts). It also says whether the two give the same bits.

    python benchmarks/kernels.py [--steps 8] [--batch 32] [--label-rows 256]

On an AVX2-only CPU both are the same kernels (ratio about 1, same bits); on a CPU with AVX-512 the
native ones may be faster and sum in another order.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path


def child(steps: int, batch: int, label_rows: int) -> dict:
    import numpy as np
    import torch
    from training import fake_rows  # benchmarks/training.py

    import myrmb_data  # noqa: F401  (pins the kernels, unless MYRMB_KERNELS=native)
    from myrmb_data.build import run_policy
    from myrmb_data.kernels import settings
    from myrmb_data.policy import Policy, PolicyConfig, ViewReadouts, readout_loss
    from myrmb_data.presets import JUDGE_WIDTH
    from myrmb_data.training import Optimisation, Trainer

    out = {"kernels": settings()}
    for task in ("high", "low"):
        cfg = PolicyConfig.for_task(task, JUDGE_WIDTH)
        rows = fake_rows(task, 2 * batch)
        torch.manual_seed(0)
        model = ViewReadouts(Policy(cfg)).to(memory_format=torch.channels_last)
        trainer = Trainer(model, Optimisation(1e-3, 1e-4), total_steps=steps + 2)

        def collate(idx, rows=rows):
            return {k: torch.from_numpy(np.ascontiguousarray(v[idx])) for k, v in rows.items()}

        order = np.arange((steps + 2) * batch) % len(rows["z"])
        trainer.run_epoch(order[: 2 * batch], batch, collate, lambda o, b, c=cfg: readout_loss(c, o, b))
        t = time.perf_counter()
        trainer.run_epoch(order[2 * batch :], batch, collate, lambda o, b, c=cfg: readout_loss(c, o, b))
        train = steps * batch / (time.perf_counter() - t)
        weights = b"".join(p.detach().numpy().tobytes() for p in model.parameters())
        labels = fake_rows(task, label_rows, seed=1)
        policy = model.policy.eval()
        run_policy(policy, labels, "fp32", threads=2)  # warm-up
        t = time.perf_counter()
        _, emb = run_policy(policy, labels, "fp32", threads=2)
        label = label_rows / (time.perf_counter() - t)
        out[task] = {
            "train": train,
            "label": label,
            "weights_sha256": hashlib.sha256(weights).hexdigest(),
            "labels_sha256": hashlib.sha256(emb.tobytes()).hexdigest(),
        }
    return out


def run(mode: str, args) -> dict:
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "MKL_CBWR")
    }
    env["MYRMB_KERNELS"] = mode
    cmd = [sys.executable, __file__, "--child", "--steps", str(args.steps), "--batch", str(args.batch)]
    cmd += ["--label-rows", str(args.label_rows)]
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=Path(__file__).parent, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--label-rows", type=int, default=256)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.steps, args.batch, args.label_rows)))
        return
    pinned, native = run("pinned", args), run("native", args)
    k = native["kernels"]
    print(f"cpu {k['cpu']} ({', '.join(k['cpu_flags'])}); native kernels {k['aten_cpu_capability']}, "
          f"pinned {pinned['kernels']['aten_cpu_capability']}")  # fmt: skip
    for task in ("high", "low"):
        for stage in ("train", "label"):
            a, b = pinned[task][stage], native[task][stage]
            what = f"{stage} judge {task}" if stage == "train" else f"label embed {task}"
            print(f"{what:<20} ours {a:7.1f} samples/s  peer {b:7.1f} samples/s  ratio {a / b:5.2f}")
        same = {s: pinned[task][f"{s}_sha256"] == native[task][f"{s}_sha256"] for s in ("weights", "labels")}
        print(f"{'':<20} same bits: trained weights {same['weights']}, label embeddings {same['labels']}")


if __name__ == "__main__":
    main()
