"""Label-embedding throughput: the build's path (channels-last; bf16 autocast by default, or fp32)
against plain fp32 eager PyTorch (NCHW) on the same policy and images; and, with --dataset, the agreement
(SRCC) of ED computed in bf16 with ED computed in fp32 by the build's judge over a build's rows (the
benchmark-level check is ``label_precision.py``).

    python benchmarks/embed.py [--task high] [--samples 128] [--width 32] [--dataset myrmb.h5 --rows 2600]
"""

from __future__ import annotations

import argparse
import copy
import json
import time

import h5py
import numpy as np
import torch
from scipy import stats

from myrmb_data.build import run_policy
from myrmb_data.judges.policy import Policy, PolicyConfig, images_to_input
from myrmb_data.sources import get_source
from myrmb_data.tasks.presets import JUDGE_WIDTH


def _plain_fp32(policy: Policy, arrays: dict, batch: int = 64, device: str = "cpu") -> None:
    """The peer: the same network, NCHW, fp32, no autocast."""
    net = copy.deepcopy(policy).to(device, memory_format=torch.contiguous_format)
    with torch.inference_mode():
        for a in range(0, len(arrays["z"]), batch):
            b = {
                k: torch.from_numpy(np.ascontiguousarray(v[a : a + batch])).to(device)
                for k, v in arrays.items()
                if k in net.input_keys
            }
            feats = [
                net.encoder.nets[v](images_to_input(b[f"images/{v}"]).contiguous()) for v in net.cfg.views
            ]
            fused = torch.stack(feats).mean(0) if net.cfg.fusion == "mean" else torch.cat(feats, 1)
            parts = [fused, net.z_fc(b["z"].float().unsqueeze(1))]
            if net.cfg.history:
                parts.append(net.hist_emb(b["history"].long()).flatten(1))
            net.trunk(torch.cat(parts, 1))


def _best(fn, repeats=3) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", default="high")
    ap.add_argument("--samples", type=int, default=128)
    ap.add_argument("--dataset", default=None)
    ap.add_argument("--rows", type=int, default=2600)
    ap.add_argument("--width", type=int, default=JUDGE_WIDTH, help="the policy's ResNet-18 base width")
    args = ap.parse_args()
    torch.manual_seed(0)
    policy = Policy(PolicyConfig.for_task(args.task, args.width)).eval().to(memory_format=torch.channels_last)
    batch = get_source().references(args.task, range(args.samples), 0, workers=2)
    arrays = {k: batch.arrays[k] for k in policy.input_keys}
    n_img = args.samples * len(policy.cfg.views)
    peer = n_img / _best(lambda: _plain_fp32(policy, arrays))
    ours = n_img / _best(lambda: run_policy(policy, arrays, "fp32"))
    bf16 = n_img / _best(lambda: run_policy(policy, arrays, "bf16"))
    print(f"embed {args.task} fp32 eager NCHW (peer)  {peer:7.1f} img/s")
    print(f"embed {args.task} fp32 channels-last      {ours:7.1f} img/s  ratio {ours / peer:5.2f}")
    print(f"embed {args.task} bf16 channels-last      {bf16:7.1f} img/s  ratio {bf16 / peer:5.2f}")
    if args.dataset:
        from myrmb_data.judges.reference import cache_dir, load_checkpoint

        with h5py.File(args.dataset) as f:
            sha = json.loads(f.attrs["policies"])[args.task]["sha256"]
            g = f[args.task]
            n = min(args.rows, len(g["ed"]))
            rows = {k: g[k][:n] for k in policy.input_keys}
        trained = next(p for p in cache_dir().glob(f"{args.task}-*.pt") if load_checkpoint(p)[2] == sha)
        pol, _, _ = load_checkpoint(trained, args.task)
        per = 26
        ref = np.repeat(np.arange(n // per) * per, per)
        keep = np.arange(len(ref)) % per != 0
        ed = {}
        for precision in ("fp32", "bf16"):
            _, emb = run_policy(pol, rows, precision, threads=2)
            ed[precision] = np.linalg.norm(emb[: len(ref)] - emb[ref], axis=1)[keep]
        rho = stats.spearmanr(ed["fp32"], ed["bf16"]).statistic
        print(f"ED agreement bf16 vs fp32 over {keep.sum()} distorted rows: SRCC {rho:.5f} (goal >= 0.999)")


if __name__ == "__main__":
    main()
