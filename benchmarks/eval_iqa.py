"""Scoring speed of the IQA methods on the test split of a build, against their reference packages.

In one run, on the same images: SSIM and PSNR here against piq (batched tensors) and scikit-image (per
image), checking that the values agree; LPIPS here (each reference view's features computed once and
reused for its distorted versions) against calling the lpips package pair by pair. The LPIPS timing
needs the AlexNet weights in the torch hub cache; without them it uses a randomly initialised AlexNet,
which costs the same (the values are then meaningless and not printed). Uses CUDA when present.

    python benchmarks/eval_iqa.py --dataset myrmb.h5 [--task high] [--refs 60]
"""

from __future__ import annotations

import argparse
import time

import h5py
import numpy as np
import piq
import torch
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

from myrmb_data.iqa import classic
from myrmb_data.store import decode


def load_pairs(path: str, task: str, refs: int, view: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference views of the first ``refs`` test references, their distorted versions, and each distorted
    image's index into the references."""
    with h5py.File(path) as f:
        g = f[task]
        split, level, rid = decode(g["split"][()]), g["level"][()], g["ref_id"][()]
        chosen = np.unique(rid[split == "test"])[:refs]
        rows = np.flatnonzero(np.isin(rid, chosen))
        images = g[f"images/{view}"][rows]
    lv, rr = level[rows], rid[rows]
    return images[lv == 0], images[lv > 0], np.searchsorted(rr[lv == 0], rr[lv > 0])


def timed(fn, repeats: int = 3):
    fn()
    best = float("inf")
    out = None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", default="myrmb.h5")
    ap.add_argument("--task", default="high")
    ap.add_argument("--view", default="wrist45")
    ap.add_argument("--refs", type=int, default=60)
    args = ap.parse_args()
    device = "cuda" if torch.cuda.is_available() else "cpu"
    ref, dist, idx = load_pairs(args.dataset, args.task, args.refs, args.view)
    n = len(dist)
    print(f"{n} distorted {args.view} views of {len(ref)} references, 128x128, device {device}")

    def ours_group(fn):
        return lambda: np.concatenate([fn(ref[r], dist[idx == r]) for r in range(len(ref))])

    x = torch.from_numpy(dist).permute(0, 3, 1, 2).float().div(255).to(device)
    y = torch.from_numpy(ref[idx]).permute(0, 3, 1, 2).float().div(255).to(device)
    for name, fn, piq_fn, sk_fn in (
        (
            "ssim",
            classic.ssim,
            lambda: piq.ssim(x, y, data_range=1.0, reduction="none").cpu().numpy(),
            lambda: np.array(
                [
                    structural_similarity(
                        r,
                        d,
                        gaussian_weights=True,
                        sigma=1.5,
                        use_sample_covariance=False,
                        data_range=255,
                        channel_axis=-1,
                    )
                    for r, d in zip(ref[idx], dist)
                ]
            ),
        ),
        (
            "psnr",
            classic.psnr,
            lambda: piq.psnr(x, y, data_range=1.0, reduction="none").cpu().numpy(),
            lambda: np.array([peak_signal_noise_ratio(r, d, data_range=255) for r, d in zip(ref[idx], dist)]),
        ),
    ):
        t_ours, v_ours = timed(ours_group(fn))
        t_piq, v_piq = timed(lambda f=piq_fn: f())
        t_sk, v_sk = timed(lambda f=sk_fn: f(), repeats=1)
        print(
            f"{name}  ours {n / t_ours:8.0f} img/s  piq {n / t_piq:7.0f} img/s  ratio {t_piq / t_ours:5.1f}  "
            f"scikit-image {n / t_sk:7.0f} img/s  ratio {t_sk / t_ours:5.1f}  "
            f"max |diff| piq {np.abs(v_ours - v_piq).max():.1e}  skimage {np.abs(v_ours - v_sk).max():.1e}"
        )
    lpips_benchmark(ref, dist, idx, device)


def lpips_benchmark(ref, dist, idx, device) -> None:
    import lpips

    from myrmb_data.core.errors import MyRMBError
    from myrmb_data.iqa.deep import LPIPSScorer

    try:
        scorer = LPIPSScorer("alex", device=device)
        real = True
    except MyRMBError:
        real = False
        scorer = LPIPSScorer.__new__(LPIPSScorer)
        scorer._lpips, scorer.device = lpips, device
        scorer.model = lpips.LPIPS(net="alex", pnet_rand=True, verbose=False).eval().to(device)
    package = scorer.model  # the same module, called the package's way: one pair at a time
    t_ours, v_ours = timed(
        lambda: np.concatenate([scorer.score_group(ref[r], dist[idx == r]) for r in range(len(ref))]),
        repeats=1,
    )

    def pairwise():
        out = []
        with torch.no_grad():
            for d, r in zip(dist, idx):
                a = torch.from_numpy(d[None]).permute(0, 3, 1, 2).float().div(255).to(device)
                b = torch.from_numpy(ref[r][None]).permute(0, 3, 1, 2).float().div(255).to(device)
                out.append(package(a, b, normalize=True).item())
        return np.array(out)

    t_pkg, v_pkg = timed(pairwise, repeats=1)
    n = len(dist)
    note = "" if real else "  (random AlexNet: weights not installed; speed only)"
    print(
        f"lpips ours {n / t_ours:7.0f} img/s  lpips package pair by pair {n / t_pkg:7.0f} img/s  "
        f"ratio {t_pkg / t_ours:5.2f}  max |diff| {np.abs(v_ours - v_pkg).max():.1e}{note}"
    )


if __name__ == "__main__":
    main()
