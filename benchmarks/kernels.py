"""What pinning the CPU kernels (``myrmb_data.core.kernels``) costs: rendering the synthetic world, the motion
blur, judge training and label embedding with the pinned AVX2 kernels ("ours") against the CPU's own
(``MYRMB_KERNELS=native``, "peer"), in one run, each in a fresh process (the kernels are chosen when the
libraries start). It also says whether the two give the same bits.

    python benchmarks/kernels.py [--steps 8] [--batch 32] [--label-rows 256] [--render-rows 64]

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


def child(steps: int, batch: int, label_rows: int, render_rows: int) -> dict:
    import numpy as np
    import torch
    from training import fake_rows  # benchmarks/training.py

    import myrmb_data  # noqa: F401  (pins the kernels, unless MYRMB_KERNELS=native)
    from myrmb_data import distortions as D
    from myrmb_data.build import run_policy
    from myrmb_data.core.kernels import settings
    from myrmb_data.core.training import Optimisation, Trainer
    from myrmb_data.judges.policy import Policy, PolicyConfig, ViewReadouts, readout_loss
    from myrmb_data.sources import get_source
    from myrmb_data.tasks.presets import JUDGE_WIDTH

    out = {"kernels": settings()}
    source = get_source("synthetic")
    for task in ("high", "low"):
        source.references(task, range(4), 0)  # warm-up
        t = time.perf_counter()
        refs = source.references(task, range(render_rows), 0)
        render = render_rows / (time.perf_counter() - t)
        view = refs.arrays[f"images/{refs.spec.views[0]}"]
        t = time.perf_counter()
        blurred = D.distort(view, "mb", 5, seed=0, keys=[(task, i, "v") for i in range(len(view))]).images
        distort = len(view) / (time.perf_counter() - t)
        pixels = hashlib.sha256(b"".join(refs.arrays[f"images/{v}"].tobytes() for v in refs.spec.views))
        out[f"{task}-data"] = {
            "render": render,
            "distort": distort,
            "images_sha256": pixels.hexdigest(),
            "blur_sha256": hashlib.sha256(blurred.tobytes()).hexdigest(),
        }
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
    from myrmb_data.core.kernels import PINNED

    env = {k: v for k, v in os.environ.items() if k not in PINNED}  # as a shell that set none of them
    env["MYRMB_KERNELS"] = mode
    cmd = [sys.executable, __file__, "--child", "--steps", str(args.steps), "--batch", str(args.batch)]
    cmd += ["--label-rows", str(args.label_rows), "--render-rows", str(args.render_rows)]
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=Path(__file__).parent, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--label-rows", type=int, default=256)
    ap.add_argument("--render-rows", type=int, default=64, help="references rendered and blurred")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.steps, args.batch, args.label_rows, args.render_rows)))
        return
    pinned, native = run("pinned", args), run("native", args)
    k = native["kernels"]
    print(f"cpu {k['cpu']} ({', '.join(k['cpu_flags'])}); native kernels {k['aten_cpu_capability']}, "
          f"pinned {pinned['kernels']['aten_cpu_capability']}")  # fmt: skip
    for task in ("high", "low"):
        a, b = pinned[f"{task}-data"], native[f"{task}-data"]
        print(line(f"render {task}", a["render"], b["render"]))
        print(line(f"motion blur 5 {task}", a["distort"], b["distort"]))
        same = a["images_sha256"] == b["images_sha256"], a["blur_sha256"] == b["blur_sha256"]
        print(f"{'':<20} same bits: images {same[0]}, blurred {same[1]}")
        for stage in ("train", "label"):
            what = f"{stage} judge {task}" if stage == "train" else f"label embed {task}"
            print(line(what, pinned[task][stage], native[task][stage]))
        same = [pinned[task][f"{s}_sha256"] == native[task][f"{s}_sha256"] for s in ("weights", "labels")]
        print(f"{'':<20} same bits: trained weights {same[0]}, label embeddings {same[1]}")


def line(what: str, ours: float, peer: float) -> str:
    return f"{what:<20} ours {ours:7.1f} samples/s  peer {peer:7.1f} samples/s  ratio {ours / peer:5.2f}"


if __name__ == "__main__":
    main()
